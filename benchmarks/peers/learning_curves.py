"""Learning curves of stochact's heads beside LeRobot's ACT, Diffusion Policy and VQ-BeT, at one wall-clock cap.

Both sides train on the same demonstrations (collected once per training seed from episode seeds 1000 x (seed + 1)
on, as the reproduction collects them) on the same machine, with the same threads, and stop at the same cap per
(method, seed). Each run saves `--points` checkpoints; every checkpoint is rolled out on the same `--episodes`
episode seeds (100000 + 1000 x seed on, as the reproduction evaluates) with the same success judgement
(`stochact.evaluation.evaluate.evaluate`), and gets a 95% Wilson interval.

- stochact: `stochact.train` in this process for `--our-steps` steps (our tuned budget), one checkpoint every
  steps / points; each `last/` checkpoint is copied out as it is written, with the seconds since the run began
  (policy construction included). A run still going at the cap is interrupted; what it saved is kept.
- LeRobot 0.4.4: our export (`stochact export --format lerobot`), then LeRobot's own `lerobot-train` in a
  subprocess of its venv (docs/peers.md) with the scaled-down configs in `LEROBOT_CONFIGS`, each change written
  beside LeRobot's default. A short probe run (`PROBE_STEPS` steps, no checkpoint) first measures its start-up
  and step time, so that `--steps` and `--save_freq` put `--points` checkpoints inside the cap (with
  `LEROBOT_STEP_MARGIN` to spare); the real run is killed (its process group) at the cap, keeping the checkpoints
  it finished. A checkpoint's seconds are its `model.safetensors`' write time since the launch, imports included.
  Its checkpoints are rolled out by `benchmarks/peers/lerobot_rollout.py`'s `LeRobotPolicy`, in the LeRobot venv
  (this file, run there with `--rollout-lerobot`). The LeRobot venv is `$LEROBOT_VENV` (default
  /tmp/stochact-lerobot); its subprocesses get this checkout's `src` on PYTHONPATH, so they use this checkout's
  stochact. `--lerobot-option act.optimizer_lr=1e-4` (repeatable) changes one more option, recorded as such.

One JSON line per (side, method, training seed, point) is printed and appended to `--results`; the plot (success
against seconds, pooled over seeds, the Wilson interval as a band) goes to `--plot`. The full comparison:

    HF_HUB_OFFLINE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1 python benchmarks/peers/learning_curves.py \\
        --task stochact/Reach-v0 --env-kwargs '{"obs_mode": "state"}' --demos 15 \\
        --methods autoregressive,independent --lerobot-policies act,diffusion,vqbet \\
        --cap-seconds 600 --points 4 --seeds 1 --episodes 50 --threads 1
    python benchmarks/peers/learning_curves.py --plot-only        # re-plot from docs/results/peers_curves.jsonl
    python benchmarks/peers/learning_curves.py --table --task stochact/Reach-v0 --results FILE   # its markdown table
    python benchmarks/peers/learning_curves.py --summary docs/results/peers_curves_*.jsonl       # ours vs the best peer

`--first-seed` adds training seeds to a results file. robomimic's side (`robomimic_curves.py`) writes the same
records, so the plot, `--table` and `--summary` take all three sides. The car's only observation is its sensors;
LeRobot's ACT needs them as robot and environment state both: `--environment-keys observation --state-keys
observation` (passed on to `stochact export`).

VQ-BeT takes exactly one camera image (LeRobot 0.4.4 refuses anything else), so on a state-only task it is
reported as skipped; run it with an `--env-kwargs` that gives the task a camera.
"""

from __future__ import annotations

import _thread
import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
LEROBOT_VENV = Path(os.environ.get("LEROBOT_VENV", "/tmp/stochact-lerobot"))
BATCH_SIZE = 64
"""Both sides' batch (LeRobot's default is 8; ours 64)."""
PROBE_STEPS = 12
"""Steps of the probe run that times LeRobot's start-up and steps; the first two are left out as warm-up."""
LEROBOT_STEP_MARGIN = 0.85
"""Fraction of the probe's step estimate that the real run is given, so that its last checkpoint lands inside
the cap despite a noisy, shared machine."""
SIDE_MARKERS = {"stochact": "o", "lerobot": "s", "robomimic": "^"}
KILL_GRACE_S = 15
"""Seconds between SIGTERM and SIGKILL of the LeRobot process group at the cap."""

LEROBOT_CONFIGS: dict[str, dict[str, tuple[Any, Any]]] = {
    "act": {
        "dim_model": (128, 512),
        "n_heads": (4, 8),
        "dim_feedforward": (512, 3200),
        "n_encoder_layers": (2, 4),
        "n_decoder_layers": (1, 1),
        "chunk_size": (10, 100),
        "n_action_steps": (10, 100),
        "pretrained_backbone_weights": (None, "ResNet18_Weights.IMAGENET1K_V1"),  # offline: no download
    },
    "diffusion": {
        "down_dims": ([64, 128, 256], [512, 1024, 2048]),
        "diffusion_step_embed_dim": (64, 128),
        "noise_scheduler_type": ("DDIM", "DDPM"),  # DDIM: few denoising steps per chunk at rollout
        "num_inference_steps": (10, None),  # None: all 100 training timesteps
        "scheduler_warmup_steps": (50, 500),  # the run has hundreds of steps, not 100k
    },
    "vqbet": {
        "n_vqvae_training_steps": (200, 20000),  # its first phase trains the VQ-VAE alone; scaled to the cap
        "gpt_n_layer": (4, 8),
        "gpt_hidden_dim": (256, 512),
        "vqvae_embedding_dim": (128, 256),
        "scheduler_warmup_steps": (50, 500),
    },
}
"""Per LeRobot policy: option -> (value used here, LeRobot 0.4.4's default). Every other option is LeRobot's."""
NEEDS_ONE_CAMERA = {"vqbet"}
"""LeRobot policies whose config refuses inputs without exactly one image."""


# ----------------------------------------------------------------------------------------------- shared
def wilson(successes: int, episodes: int) -> list[float]:
    from stochact.evaluation.evaluate import wilson_interval

    return [round(bound, 3) for bound in wilson_interval(successes, episodes)]


def append_records(path: Path, records: list[dict[str, Any]]) -> None:
    """Append JSON lines to `path`, rewriting it atomically (the file is small)."""
    from stochact.outputs import write_text

    path.parent.mkdir(parents=True, exist_ok=True)
    old = path.read_text() if path.is_file() else ""
    write_text(path, old + "".join(json.dumps(record) + "\n" for record in records))


def ensure_dataset(work: Path, task: str, env_kwargs: dict[str, Any], demos: int, seed: int) -> Path:
    """This task's and seed's demonstrations (episode seeds from 1000 x (seed + 1)), collected unless already on
    disk (a file whose key differs, e.g. other env kwargs, is collected again)."""
    from stochact.data.collect import collect
    from stochact.outputs import write_text

    path = work / "data" / f"{task.split('/')[-1]}-seed{seed}.hdf5"
    key = {"task": task, "env_kwargs": env_kwargs, "demos": demos, "seed": 1000 * (seed + 1)}
    key_path = path.with_suffix(".json")
    if path.is_file() and key_path.is_file() and json.loads(key_path.read_text()) == key:
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    collect(task, demos, seed=key["seed"], out=path, env_kwargs=env_kwargs, progress=False, require_success=True)
    write_text(key_path, json.dumps(key))
    return path


def point_record(base: dict[str, Any], point: int, steps: int, seconds: float, result: dict[str, Any]) -> dict[str, Any]:
    successes, episodes = result["successes"], result["episodes"]
    return {**base, "point": point, "steps": steps, "seconds": round(seconds, 1), "successes": successes,
            "episodes": episodes, "success_rate": round(successes / episodes, 3), "ci95": wilson(successes, episodes)}


# ----------------------------------------------------------------------------------------------- stochact side
class CheckpointCopier(threading.Thread):
    """Copies each new `run/last/` out to `run/points/<step>` as `stochact.train` writes it, with its seconds since
    `start`; interrupts the training (KeyboardInterrupt in the main thread) once `cap_s` has passed."""

    def __init__(self, run: Path, start: float, cap_s: float):
        super().__init__(daemon=True)
        self.folder, self.start_time, self.cap_s = run, start, cap_s
        self.points: list[tuple[int, float, Path]] = []
        self.done = threading.Event()
        self.lock = threading.Lock()
        self.capped = False

    def poll(self) -> None:
        from stochact.training.checkpoint import LAST, PROGRESS_FILE

        progress = self.folder / LAST / PROGRESS_FILE
        try:
            step, written = json.loads(progress.read_text())["step"], progress.stat().st_mtime
        except (FileNotFoundError, json.JSONDecodeError):
            return  # not written yet, or being swapped in
        if self.points and self.points[-1][0] == step:
            return
        target = self.folder / "points" / f"{step:07d}"
        shutil.rmtree(target, ignore_errors=True)
        shutil.copytree(self.folder / LAST, target)
        if json.loads((target / PROGRESS_FILE).read_text())["step"] == step:  # not swapped while copying
            self.points.append((step, written - self.start_time, target))

    def run(self) -> None:
        while not self.done.wait(0.05):
            self.poll()
            with self.lock:  # never after `finish`: the interrupt must land inside the training's try block
                if time.time() - self.start_time > self.cap_s and not self.capped and not self.done.is_set():
                    self.capped = True
                    _thread.interrupt_main()

    def finish(self) -> None:
        """Stop watching; no interrupt comes after this returns."""
        with self.lock:
            self.done.set()


def run_ours(method: str, dataset: Path, work: Path, seed: int, args: argparse.Namespace) -> list[dict[str, Any]]:
    import torch

    import stochact
    from stochact.data.hdf5 import load_demonstrations
    from stochact.evaluation.evaluate import evaluate

    torch.set_num_threads(args.threads)
    run = work / "stochact" / method / f"seed{seed}"
    shutil.rmtree(run, ignore_errors=True)
    run.mkdir(parents=True)
    every = max(1, args.our_steps // args.points)
    start = time.time()
    copier = CheckpointCopier(run, start, args.cap_seconds)
    copier.start()
    try:
        demos, info = load_demonstrations(dataset)
        policy = stochact.make_policy(method, info.observation_space, info.action_space, seed=seed, demonstrations=demos)
        stochact.train(policy, demos, steps=args.our_steps, batch_size=BATCH_SIZE, seed=seed, progress=False,
                       episode_index=info.episode_index(), checkpoint_dir=run, checkpoint_every=every)
        copier.finish()
    except KeyboardInterrupt:
        if not copier.capped:
            raise
    finally:
        copier.finish()
        copier.join()
        copier.poll()  # the final checkpoint, written just before train returned
    base = {"bench": "peers_curves", "side": "stochact", "method": method, "seed": seed, "task": args.task,
            "env_kwargs": args.env_kwargs, "demos": len(info.episodes), "cap_s": args.cap_seconds,
            "eval_seed": 100_000 + 1000 * seed, "threads": args.threads, "capped": copier.capped,
            "config": {"steps": args.our_steps, "checkpoint_every": every, "batch_size": BATCH_SIZE,
                       "policy": policy.config_dict()["policy"]}}
    records = []
    for point, (step, seconds, folder) in enumerate(copier.points):
        trained = stochact.load_policy(folder)
        result = evaluate(trained, args.task, args.env_kwargs, episodes=args.episodes, seed=base["eval_seed"],
                          num_envs=1, fidelity=None, diagnostics=None)
        records.append(point_record(base, point, step, seconds, {"successes": result.successes,
                                                                  "episodes": args.episodes}))
        print(json.dumps(records[-1]), flush=True)
    return records


# ----------------------------------------------------------------------------------------------- LeRobot side
def lerobot_env(threads: int) -> dict[str, str]:
    return {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONPATH": str(ROOT / "src")}


def export(dataset: Path, task_text: str, key_options: list[str]) -> Path:
    """Our LeRobot export of `dataset`, written by `stochact export` (once per dataset and key split)."""
    out = dataset.with_name(dataset.stem + "-lerobot")
    stamp = out / ".source"
    source = " ".join([str(dataset.stat().st_mtime), *key_options])
    if not (stamp.is_file() and stamp.read_text() == source):
        shutil.rmtree(out, ignore_errors=True)
        subprocess.run([sys.executable, "-m", "stochact", "export", str(dataset), "--format", "lerobot", "--out",
                        str(out), "--task", task_text, *key_options], check=True, stdout=subprocess.DEVNULL)
        stamp.write_text(source)
    return out


def lerobot_options(policy: str, extra: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The `--policy.*` values of `policy`: LEROBOT_CONFIGS' changes, then the command line's `--lerobot-option`s."""
    return {**{name: used for name, (used, _) in LEROBOT_CONFIGS[policy].items()}, **extra.get(policy, {})}


def lerobot_args(policy: str, options: dict[str, Any], export_dir: Path, output: Path, steps: int, save_freq: int,
                 seed: int, log_freq: int, save: bool) -> list[str]:
    flags = []
    for name, value in options.items():
        text = "null" if value is None else json.dumps(value, separators=(",", ":")) if isinstance(value, list) else str(value)
        flags.append(f"--policy.{name}={text}")
    return [
        f"--policy.type={policy}", *flags, "--policy.device=cpu", "--policy.push_to_hub=false",
        f"--dataset.repo_id=local/{export_dir.name}", f"--dataset.root={export_dir}", "--dataset.video_backend=pyav",
        f"--steps={steps}", f"--batch_size={BATCH_SIZE}", "--num_workers=0", f"--log_freq={log_freq}",
        f"--save_freq={save_freq}", f"--save_checkpoint={str(save).lower()}", "--eval_freq=0",
        "--wandb.enable=false", f"--seed={seed}", f"--output_dir={output}",
    ]


def launch(arguments: list[str], log: Path, threads: int, cap_s: float) -> tuple[float, int | None]:
    """Run `lerobot-train` for at most `cap_s` seconds; returns its launch time and exit code (None: killed)."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as out:
        start = time.time()
        process = subprocess.Popen([str(LEROBOT_VENV / "bin" / "lerobot-train"), *arguments], stdout=out,
                                   stderr=subprocess.STDOUT, env=lerobot_env(threads), start_new_session=True)
        try:
            return start, process.wait(timeout=cap_s)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGTERM)
            try:
                process.wait(timeout=KILL_GRACE_S)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait()
            return start, None


def probe(policy: str, options: dict[str, Any], export_dir: Path, work: Path, seed: int, threads: int,
          cap_s: float) -> dict[str, float]:
    """Start-up seconds (launch to the first step) and mean seconds per step of a short lerobot-train run."""
    log = work / "probe.log"
    output = work / "probe"
    shutil.rmtree(output, ignore_errors=True)
    start, code = launch(lerobot_args(policy, options, export_dir, output, PROBE_STEPS, PROBE_STEPS, seed, 1, False), log,
                         threads, cap_s)
    total = time.time() - start
    step_s = []
    for line in log.read_text().splitlines():
        fields = dict(part.split(":", 1) for part in line.split() if part.startswith(("updt_s:", "data_s:")))
        if len(fields) == 2:
            step_s.append(float(fields["updt_s"]) + float(fields["data_s"]))
    if code != 0 or len(step_s) < 3:
        tail = " | ".join(log.read_text().splitlines()[-3:])
        raise RuntimeError(f"lerobot-train probe for {policy} failed (exit {code}; see {log}): {tail}")
    per_step = statistics.mean(step_s[2:])  # a mean: LeRobot's loader stalls at every epoch boundary
    return {"startup_s": round(total - sum(step_s), 1), "step_s": round(per_step, 4), "probe_s": round(total, 1)}


def finished_checkpoints(output: Path, start: float) -> list[tuple[int, float, Path]]:
    """(step, seconds since launch, pretrained_model folder) of every checkpoint that lerobot-train completed:
    those up to the one its `last` link names, which it moves only after a checkpoint is whole."""
    root = output / "checkpoints"
    last = root / "last"
    if not last.exists():
        return []
    newest = int(last.resolve().name)
    found = []
    for folder in sorted(root.iterdir()):
        if folder.name.isdigit() and int(folder.name) <= newest:
            model = folder / "pretrained_model"
            found.append((int(folder.name), (model / "model.safetensors").stat().st_mtime - start, model))
    return found


def rollout(export_dir: Path, folders: list[Path], episodes: int, eval_seed: int, threads: int) -> list[dict[str, Any]]:
    """Roll checkpoints out in the LeRobot venv (this file with --rollout-lerobot); one result per folder."""
    command = [str(LEROBOT_VENV / "bin" / "python"), str(Path(__file__).resolve()), "--rollout-lerobot",
               "--dataset", str(export_dir), "--episodes", str(episodes), "--eval-seed", str(eval_seed),
               "--threads", str(threads), *map(str, folders)]
    done = subprocess.run(command, env=lerobot_env(threads), capture_output=True, text=True,
                          check=False)
    lines = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or len(lines) != len(folders):
        raise RuntimeError(f"LeRobot rollout failed (exit {done.returncode}): {done.stderr.strip().splitlines()[-1:]}")
    return lines


def run_lerobot(policy: str, dataset: Path, work: Path, seed: int, args: argparse.Namespace) -> list[dict[str, Any]]:
    key_options = [option for flag, keys in (("--environment-keys", args.environment_keys), ("--state-keys", args.state_keys))
                   if keys is not None for option in (flag, keys)]
    export_dir = export(dataset, args.task_text, key_options)
    info = json.loads((export_dir / "meta" / "info.json").read_text())
    cameras = [name for name, feature in info["features"].items() if feature["dtype"] in ("video", "image")]
    base = {"bench": "peers_curves", "side": "lerobot", "method": policy, "seed": seed, "task": args.task,
            "env_kwargs": args.env_kwargs, "demos": info["total_episodes"], "cap_s": args.cap_seconds,
            "eval_seed": 100_000 + 1000 * seed, "threads": args.threads,
            "state_layout": info["stochact"]["state_layout"]}
    if policy in NEEDS_ONE_CAMERA and len(cameras) != 1:
        skipped = {**base, "skipped": f"LeRobot's {policy} needs exactly one camera; this export has {len(cameras)} "
                                      "(give the task a camera with --env-kwargs)"}
        print(json.dumps(skipped), flush=True)
        return [skipped]
    run = work / "lerobot" / policy / f"seed{seed}"
    run.mkdir(parents=True, exist_ok=True)
    options = lerobot_options(policy, args.lerobot_option)
    timing = probe(policy, options, export_dir, run, seed, args.threads, args.cap_seconds)
    steps = max(args.points, int((args.cap_seconds - timing["startup_s"]) / timing["step_s"] * LEROBOT_STEP_MARGIN))
    save_freq = max(1, steps // args.points)
    steps = save_freq * args.points
    output = run / "train"
    shutil.rmtree(output, ignore_errors=True)
    start, code = launch(lerobot_args(policy, options, export_dir, output, steps, save_freq, seed, max(1, save_freq // 4),
                                      True),
                         run / "train.log", args.threads, args.cap_seconds)
    checkpoints = finished_checkpoints(output, start)
    base.update(capped=code is None, startup_s=timing["startup_s"], config={
        "lerobot": "0.4.4", "steps": steps, "save_freq": save_freq, "batch_size": BATCH_SIZE, "probe": timing,
        "changes": {name: {"used": used, "lerobot_default": default}
                    for name, (used, default) in LEROBOT_CONFIGS[policy].items()},
        "command_line_options": args.lerobot_option.get(policy, {})})
    if code not in (0, None):
        raise RuntimeError(f"lerobot-train {policy} exited {code}; see {run / 'train.log'}")
    results = rollout(export_dir, [folder for _, _, folder in checkpoints], args.episodes, base["eval_seed"], args.threads)
    records = []
    for point, ((step, seconds, _), result) in enumerate(zip(checkpoints, results)):
        records.append(point_record(base, point, step, seconds, result))
        print(json.dumps(records[-1]), flush=True)
    return records


def rollout_main(args: argparse.Namespace) -> None:
    """In the LeRobot venv: evaluate each checkpoint folder, one JSON line each."""
    import torch

    sys.path.insert(0, str(HERE))
    from lerobot_rollout import LeRobotPolicy

    from stochact.evaluation.evaluate import evaluate

    torch.set_num_threads(args.threads)
    for folder in args.checkpoints:
        policy = LeRobotPolicy(Path(folder), args.dataset)
        result = evaluate(policy, policy.env_name, policy.env_kwargs, episodes=args.episodes, seed=args.eval_seed,
                          num_envs=1, fidelity=None, diagnostics=None)
        print(json.dumps({"checkpoint": folder, "successes": result.successes, "episodes": args.episodes}), flush=True)


# ----------------------------------------------------------------------------------------------- plot and table
def curve_records(results: Path, task: str) -> list[dict[str, Any]]:
    if not results.is_file():
        raise SystemExit(f"error: no results file {results}; run without --plot-only first, or pass --results")
    records = [r for r in map(json.loads, results.read_text().splitlines()) if r.get("task") == task and "point" in r]
    if not records:
        raise SystemExit(f"error: {results} holds no learning-curve points for task {task!r}; run it first or pass --task")
    return records


def curve_label(record: dict[str, Any]) -> str:
    """Side and method, with the options a run changed from the recorded defaults (e.g. a learning rate) and, for a
    peer, its cap: the cap sets where a peer's checkpoints fall, so runs under different caps are not pooled (ours
    finish their fixed steps well inside any cap)."""
    options = record.get("config", {}).get("command_line_options") or {}
    extra = [f"{name}={value}" for name, value in sorted(options.items())]
    if record["side"] != "stochact":
        extra.append(f"cap {record['cap_s']:g} s")
    return f"{record['side']} {record['method']}" + (f" ({', '.join(extra)})" if extra else "")


def pooled_curves(records: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Per curve (`curve_label`), its points in order, pooled over training seeds: successes and episodes summed,
    steps and seconds averaged, with the Wilson interval of the pooled rate."""
    curves: dict[str, list[dict[str, Any]]] = {}
    for label in sorted({curve_label(r) for r in records}):
        mine = [r for r in records if curve_label(r) == label]
        points = []
        for point in sorted({r["point"] for r in mine}):
            at = [r for r in mine if r["point"] == point]
            wins, total = sum(r["successes"] for r in at), sum(r["episodes"] for r in at)
            points.append({"steps": round(statistics.mean(r["steps"] for r in at)),
                           "seconds": statistics.mean(r["seconds"] for r in at), "successes": wins, "episodes": total,
                           "seeds": len(at), "ci95": wilson(wins, total)})
        curves[label] = points
    return curves


def plot(results: Path, task: str, path: Path) -> None:
    """Success against seconds for every curve of `task` in `results`, pooled over seeds per point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import ScalarFormatter

    from stochact.outputs import save_figure

    records = curve_records(results, task)
    figure, axes = plt.subplots(figsize=(7, 4.5))
    for label, points in pooled_curves(records).items():
        side = label.split()[0]
        x = [p["seconds"] for p in points]
        line, = axes.plot(x, [p["successes"] / p["episodes"] for p in points], marker=SIDE_MARKERS.get(side, "s"),
                          linestyle="-" if side == "stochact" else "--", label=label)
        axes.fill_between(x, [p["ci95"][0] for p in points], [p["ci95"][1] for p in points], color=line.get_color(),
                          alpha=0.15)
    cap = max(r["cap_s"] for r in records)
    axes.axvline(cap, color="grey", linewidth=0.8, linestyle=":")
    axes.set_xscale("log")
    axes.xaxis.set_major_formatter(ScalarFormatter())
    axes.set_xlabel("training wall-clock seconds (1 thread; the peers' include their start-up and data loading)")
    axes.set_ylabel("success (95% Wilson interval)")
    axes.set_ylim(-0.02, 1.02)
    seeds = len({r["seed"] for r in records})
    axes.set_title(f"{task}: success vs training time (cap {cap:g} s, {seeds} seed(s))")
    axes.legend(loc="lower right", fontsize=8)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(figure, path, dpi=120)
    print(f"wrote {path}")


def table(results: Path, task: str) -> str:
    """The markdown table of `task`'s curves: every point (steps, seconds: successes of episodes, pooled over
    seeds), the best point with its interval, and the seconds it took to get there."""
    rows = ["| curve | seeds | steps (seconds): successes | best [95% CI] | at (s) |", "|---|---|---|---|---|"]
    for label, points in pooled_curves(curve_records(results, task)).items():
        cells = ", ".join(f"{p['steps']} ({p['seconds']:.0f}): {p['successes']}/{p['episodes']}" for p in points)
        best = max(points, key=_score)
        at = f"{best['seconds']:.0f}" if best["successes"] else "—"
        rows.append(f"| {label} | {max(p['seeds'] for p in points)} | {cells} | {_rate(best)} | {at} |")
    return "\n".join(rows)


def summary(results: list[Path]) -> str:
    """One markdown row per task in `results`: our best curve's best point against the best peer curve's, their
    ratio, and each side at the other's best time (equal wall-clock). The ratio's bounds divide the Wilson
    bounds (ours low / peer high, ours high / peer low): conservative, as neither rate is known exactly."""
    rows = [("| task | seeds (ours / peer) | ours: best [95% CI] at s | peer: best [95% CI] at s | ratio [bounds] | "
             "peer at our best time | ours at the peer's best time |"), "|---|---|---|---|---|---|---|"]
    for path in results:
        records = [r for r in map(json.loads, path.read_text().splitlines()) if "point" in r]
        for task in sorted({r["task"] for r in records}):
            curves = pooled_curves([r for r in records if r["task"] == task])
            best = {label: max(points, key=_score) for label, points in curves.items()}
            ours = {label: point for label, point in best.items() if label.startswith("stochact ")}
            peers = {label: point for label, point in best.items() if not label.startswith("stochact ")}
            if not ours or not peers:
                continue
            mine, theirs = _best_curve(ours), _best_curve(peers)
            a, b = best[mine], best[theirs]
            peer_at = f"at {b['seconds']:.0f}" if b["successes"] else "at every point"
            ours_then = _at_time(curves[mine], b["seconds"]) if b["successes"] else "—"
            rows.append(f"| {task.split('/')[-1]} | {a['seeds']} / {b['seeds']} | {mine.split(' ', 1)[1]}: {_rate(a)} at "
                        f"{a['seconds']:.0f} | {theirs}: {_rate(b)} {peer_at} | {_ratio(a, b)} | "
                        f"{_at_time(curves[theirs], a['seconds'])} | {ours_then} |")
    return "\n".join(rows)


def _score(point: dict[str, Any]) -> tuple[float, float]:
    """A point's rank: the higher success rate, then the earlier."""
    return point["successes"] / point["episodes"], -point["seconds"]


def _ratio(ours: dict[str, Any], peer: dict[str, Any]) -> str:
    """Our success rate over the peer's, with the Wilson bounds divided crosswise; "inf" where a divisor is 0."""
    def divide(a: float, b: float) -> str:
        return f"{a / b:.2f}" if b > 0 else "inf"

    (low_a, high_a), (low_b, high_b) = ours["ci95"], peer["ci95"]
    rate_a, rate_b = ours["successes"] / ours["episodes"], peer["successes"] / peer["episodes"]
    return divide(rate_a, rate_b) if not rate_b else f"{divide(rate_a, rate_b)} [{divide(low_a, high_b)}, {divide(high_a, low_b)}]"


def _best_curve(best: dict[str, dict[str, Any]]) -> str:
    return max(best, key=lambda label: _score(best[label]))


def _rate(point: dict[str, Any]) -> str:
    low, high = point["ci95"]
    return f"{100 * point['successes'] / point['episodes']:.0f}% [{100 * low:.0f}, {100 * high:.0f}]"


def _at_time(points: list[dict[str, Any]], seconds: float) -> str:
    """A curve's latest point at or before `seconds`: what it had reached by then."""
    before = [p for p in points if p["seconds"] <= seconds]
    return f"{_rate(before[-1])} ({before[-1]['seconds']:.0f} s)" if before else "no checkpoint yet"


# ----------------------------------------------------------------------------------------------- main
def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="stochact/Reach-v0", help="stochact task id")
    parser.add_argument("--env-kwargs", type=json.loads, default={"obs_mode": "state"}, help="the task's env kwargs, JSON")
    parser.add_argument("--task-text", default="reach the target", help="the export's language instruction")
    parser.add_argument("--environment-keys", default=None,
                        help="observation keys LeRobot sees as observation.environment_state (stochact export's option)")
    parser.add_argument("--state-keys", default=None,
                        help="observation keys LeRobot sees as observation.state (stochact export's option); the car's "
                             "flat observation goes to both, for ACT: --environment-keys observation --state-keys observation")
    parser.add_argument("--demos", type=int, default=15, help="demonstrations per training seed")
    parser.add_argument("--methods", default="autoregressive,independent", help="our heads, comma-separated ('' for none)")
    parser.add_argument("--lerobot-policies", default="act,diffusion,vqbet", help=f"of {', '.join(LEROBOT_CONFIGS)} ('' for none)")
    parser.add_argument("--lerobot-option", action="append", default=[], metavar="POLICY.NAME=VALUE",
                        help="one more LeRobot policy option, e.g. act.optimizer_lr=1e-4 (JSON values; repeatable)")
    parser.add_argument("--cap-seconds", type=float, default=600, help="wall-clock cap per (method, seed) training run")
    parser.add_argument("--points", type=int, default=4, help="checkpoints evaluated per run")
    parser.add_argument("--our-steps", type=int, default=3000, help="stochact's gradient steps (the reproduction's)")
    parser.add_argument("--seeds", type=int, default=1, help="training seeds first-seed .. first-seed + seeds - 1")
    parser.add_argument("--first-seed", type=int, default=0, help="the first training seed (to add seeds to a results file)")
    parser.add_argument("--episodes", type=int, default=50, help="evaluation episodes per checkpoint")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of every training and rollout")
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "peers_curves", help="datasets, runs and logs")
    parser.add_argument("--results", type=Path, default=ROOT / "docs" / "results" / "peers_curves.jsonl")
    parser.add_argument("--plot", type=Path, default=None, help="default: docs/results/peers_<task name>.png")
    parser.add_argument("--plot-only", action="store_true", help="only re-plot --task from --results")
    parser.add_argument("--table", action="store_true", help="only print --task's markdown table from --results")
    parser.add_argument("--summary", type=Path, nargs="+", metavar="RESULTS",
                        help="only print the per-task comparison (ours against the best peer) of these results files")
    parser.add_argument("--rollout-lerobot", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--dataset", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--eval-seed", type=int, help=argparse.SUPPRESS)
    parser.add_argument("checkpoints", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args()
    args.methods = [m for m in args.methods.split(",") if m]
    args.lerobot_policies = [p for p in args.lerobot_policies.split(",") if p]
    unknown = [p for p in args.lerobot_policies if p not in LEROBOT_CONFIGS]
    if unknown:
        parser.error(f"unknown --lerobot-policies {unknown}; known: {', '.join(LEROBOT_CONFIGS)}")
    options: dict[str, dict[str, Any]] = {}
    for option in args.lerobot_option:
        key, equals, text = option.partition("=")
        policy, dot, name = key.partition(".")
        if not (equals and dot and name) or policy not in LEROBOT_CONFIGS:
            parser.error(f"--lerobot-option {option!r} is not POLICY.NAME=VALUE with POLICY one of {', '.join(LEROBOT_CONFIGS)}")
        try:
            options.setdefault(policy, {})[name] = json.loads(text)
        except json.JSONDecodeError:
            options.setdefault(policy, {})[name] = text
    args.lerobot_option = options
    if args.points < 1 or args.seeds < 1 or args.first_seed < 0 or args.episodes < 1 or args.cap_seconds <= 0 or args.our_steps < args.points:
        parser.error("need --points, --seeds, --episodes >= 1, --first-seed >= 0, --cap-seconds > 0 and --our-steps >= --points")
    if args.plot is None:
        args.plot = ROOT / "docs" / "results" / f"peers_{args.task.split('/')[-1].split('-')[0]}.png"
    return args


def main() -> None:
    args = parse_args()
    if args.rollout_lerobot:
        rollout_main(args)
        return
    if args.table:
        print(table(args.results, args.task))
        return
    if args.summary:
        print(summary(args.summary))
        return
    if not args.plot_only:
        import stochact

        unknown = [m for m in args.methods if m not in stochact.methods()]
        if unknown:
            raise SystemExit(f"error: unknown --methods {unknown}; known: {', '.join(stochact.methods())}")
        if args.lerobot_policies and not (LEROBOT_VENV / "bin" / "lerobot-train").is_file():
            raise SystemExit(f"error: no lerobot-train in {LEROBOT_VENV}; install LeRobot 0.4.4 there (docs/peers.md)")
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            dataset = ensure_dataset(args.work, args.task, args.env_kwargs, args.demos, seed)
            for method in args.methods:
                append_records(args.results, run_ours(method, dataset, args.work, seed, args))
            for policy in args.lerobot_policies:
                try:
                    records = run_lerobot(policy, dataset, args.work, seed, args)
                except RuntimeError as err:  # recorded with its reason (the log named in it); the others go on
                    records = [{"bench": "peers_curves", "side": "lerobot", "method": policy, "seed": seed,
                                "task": args.task, "error": str(err)}]
                    print(json.dumps(records[0]), flush=True)
                append_records(args.results, records)
    plot(args.results, args.task, args.plot)


if __name__ == "__main__":
    main()

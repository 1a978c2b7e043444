"""Memory options on our tasks: observation history (`n_obs_steps`), the recurrent encoder (`recurrent="gru"`), the
policy's previous action (`previous_actions=1`) and the variational head's per-episode latent
(`latent_resample="episode"`), against the same heads without them. JSON lines, one per measurement.

    python benchmarks/bench_memory.py --part cue      # the delayed-cue task: every head with H = 1 and H = delay + 1
    python benchmarks/bench_memory.py --part drive    # DriveStraight's styles, 3 seeds x 50 episodes per variant
    python benchmarks/bench_memory.py --part tasks --variants previous1,history4   # every task: does an option cost success?
    python benchmarks/bench_memory.py --part tasks --variants one-step,history4 --ema-decay 0.995   # both sides averaged
    python benchmarks/bench_memory.py --part cost     # batch-1 latency and training samples/s for H = 1, 2, 4
    python benchmarks/bench_memory.py --part state    # how a GRU's state is carried at rollout, on chained cues

`cue` trains each head on `stochact.data.delayed_cue` (the answer depends on a cue shown `delay` steps before)
and scores fresh episodes through `policy.actor`. `drive` runs reproduction cells (`stochact.experiments.reproduce`: the same
10 demonstrations per seed, 5000 steps, 50 evaluation episodes) with each variant's options added, and puts each
style's share of the successes beside its share of the demonstrations (the dataset's episode modes); a variant
reproduces the styles when every share is within 0.10 of the demonstrations'. Each cell also gives its mean mode
switches per episode beside the demonstrator's (`stochact eval`'s per-step modes). `cost` times the Reach-from-state
policy (the reproduction's network) for each H on one thread. `state` trains a GRU policy on delayed-cue windows
(T = delay + 1) and rolls it out on one long episode of chained cues (a blank step between sub-tasks, so that
they do not line up with multiples of T), scoring each answer under four ways of carrying the GRU's state: the
window rerun every step (what training saw), stochact's T staggered states (`stochact.model.recurrent`), one state
from the episode's start, and one state reset every T steps (robomimic's BC-RNN rollout).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
COMMITTED = (ROOT / "docs" / "results" / "results.json", ROOT / "docs" / "results" / "beyond" / "joint" / "results.json")
"""The committed reproduction, whose one-step DriveStraight cells a run without the "one-step" variant compares with."""
CUE_METHODS = "independent,autoregressive,gan,variational,joint,diffusion,flow"
DRIVE_VARIANTS = {
    "one-step": {},
    "history4": {"n_obs_steps": 4},
    "episode-latent": {"latent_resample": "episode"},
    "gru10": {"recurrent": "gru", "seq_length": 10},
    "previous1": {"previous_actions": 1},
}
"""Options each DriveStraight variant adds to the reproduction cell's (the latent only for the variational head)."""
TOLERANCE = 0.10
"""Largest gap between a style's share of the successes and of the demonstrations for the style to count as kept."""


def cue(methods: list[str], seeds: int, delay: int, steps: int) -> list[dict]:
    import stochact
    from stochact.data.delayed_cue import delayed_cue

    records = []
    for method in methods:
        for n_obs_steps in (1, delay + 1):
            for seed in range(seeds):
                task = delayed_cue(seed=seed, delay=delay, episodes=200)
                policy = stochact.make_policy(method, task.observation_space, task.action_space, seed=seed,
                                              n_obs_steps=n_obs_steps, trunk_sizes=(64,), feature_dim=32)
                stochact.train(policy, task.demonstrations, steps=steps, batch_size=64, seed=seed, progress=False,
                               episode_index=task.episode_index)
                rate = task.success_rate(policy, episodes=200, seed=1000 + seed)
                records.append({"part": "cue", "method": method, "n_obs_steps": n_obs_steps, "delay": delay, "seed": seed,
                                "steps": steps, "success_rate": rate})
                print(json.dumps(records[-1]), flush=True)
    return records


def run_memory_cell(out: str, cell) -> dict:
    from stochact.data.hdf5 import load_demonstrations
    from stochact.evaluation.evaluate import demonstration_mode_counts
    from stochact.experiments.reproduce import ensure_dataset, run_cell

    dataset = ensure_dataset(Path(out), cell)
    record = run_cell(Path(out), cell, dataset)
    info = load_demonstrations(dataset)[1]
    return {"task": cell.task, "method": cell.method, "seed": cell.seed, "successes": record["successes"],
            "episodes": record["episodes"], "success_rate": record["success_rate"], "modes": record["modes"],
            "demonstration_modes": demonstration_mode_counts(e.mode for e in info.episodes),
            "mode_switches": record.get("mode_switches_mean"),
            "demonstrator_mode_switches": record.get("demonstrator_mode_switches_mean"),
            "train_s": round(record["train_seconds"], 1)}


def run_variant_cells(part: str, jobs: list[tuple[str, object]], workers: int) -> list[dict]:
    """Each (variant, cell) job's record, run `workers` at a time in folders of their own, printed as it lands."""
    records = []
    with tempfile.TemporaryDirectory() as root, ProcessPoolExecutor(workers) as pool:
        futures = [(variant, pool.submit(run_memory_cell, os.path.join(root, variant), cell)) for variant, cell in jobs]
        for variant, future in futures:
            records.append({"part": part, "variant": variant, "options": DRIVE_VARIANTS[variant], **future.result()})
            print(json.dumps(records[-1]), flush=True)
    return records


def shares(counts: dict[str, int]) -> dict[str, float]:
    total = sum(counts.values())
    return {mode: round(count / total, 3) if total else 0.0 for mode, count in counts.items()}


def committed_one_step(methods: list[str], seeds: int, tasks: tuple[str, ...] = ("DriveStraight",)) -> list[dict]:
    """The committed reproduction's cells of `tasks` (the one-step variant, which CPU training reproduces
    exactly), as this script's records; their demonstrations' modes are filled in from the runs of the same seeds."""
    records = []
    for path in COMMITTED:
        for entry in json.loads(path.read_text())["cells"]:
            cell, result = entry["cell"], entry["result"]
            if cell["task"] in tasks and cell["method"] in methods and cell["seed"] < seeds:
                records.append({"part": "drive", "variant": "one-step", "options": {}, "task": cell["task"],
                                "method": cell["method"], "seed": cell["seed"], "successes": result["successes"],
                                "episodes": result["episodes"], "modes": result["modes"], "committed": str(path.relative_to(ROOT))})
    return records


def drive(methods: list[str], seeds: int, workers: int, variants: list[str]) -> list[dict]:
    from stochact.evaluation.evaluate import wilson_interval
    from stochact.experiments.reproduce import ReproduceConfig, plan

    config = ReproduceConfig(tasks=("DriveStraight",), methods=tuple(methods), seeds=seeds, fidelity=False)
    jobs = []
    for variant in variants:
        options = DRIVE_VARIANTS[variant]
        for cell in plan(config):
            if "latent_resample" in options and cell.method != "variational":
                continue
            jobs.append((variant, dataclasses.replace(cell, policy_kwargs={**cell.policy_kwargs, **options})))
    records = run_variant_cells("drive", jobs, workers)
    demonstrated = {r["seed"]: r["demonstration_modes"] for r in records}
    if "one-step" not in variants:
        records += [{**r, "demonstration_modes": demonstrated[r["seed"]]}
                    for r in committed_one_step(methods, seeds) if r["seed"] in demonstrated]
    summaries = []
    for variant in DRIVE_VARIANTS:
        for method in methods:
            cells = [r for r in records if r["variant"] == variant and r["method"] == method]
            if not cells:
                continue
            wins, total = sum(r["successes"] for r in cells), sum(r["episodes"] for r in cells)
            modes = {m: sum(r["modes"].get(m, 0) for r in cells) for m in cells[0]["modes"]}
            demo_modes = {m: sum(r["demonstration_modes"].get(m, 0) for r in cells) for m in modes}
            policy_shares, demo_shares = shares(modes), shares(demo_modes)
            gap = max(abs(policy_shares[m] - demo_shares[m]) for m in modes)
            low, high = wilson_interval(wins, total)
            summaries.append({"part": "drive", "variant": variant, "method": method, "seeds": len(cells),
                              "episodes": total, "success": round(wins / total, 3), "ci95": [round(low, 3), round(high, 3)],
                              "modes": modes, "mode_shares": policy_shares, "demonstration_mode_shares": demo_shares,
                              "largest_share_gap": round(gap, 3), "styles_kept": gap <= TOLERANCE})
            print(json.dumps(summaries[-1]), flush=True)
    return records + summaries


def every_task(methods: list[str], seeds: int, workers: int, variants: list[str], ema_decay: float | None) -> list[dict]:
    """Each memory variant on every task of the reproduction, beside the one-step cells: whether an option costs a
    task's best head success (pooled over seeds, 95% Wilson intervals). The one-step cells are the committed ones,
    unless `ema_decay` is given: then every variant, one-step included, hands back its weights' moving average and
    the one-step cells are trained here too (`--variants one-step,...`)."""
    from stochact.evaluation.evaluate import wilson_interval
    from stochact.experiments.reproduce import TASKS, ReproduceConfig, plan

    if ema_decay is not None and "one-step" not in variants:
        raise ValueError("--ema-decay trains the one-step cells too: add one-step to --variants")
    config = ReproduceConfig(tasks=tuple(TASKS), methods=tuple(methods), seeds=seeds, fidelity=False)
    jobs = [(variant, dataclasses.replace(cell, policy_kwargs={**cell.policy_kwargs, **DRIVE_VARIANTS[variant]},
                                          ema_decay=ema_decay))
            for variant in variants for cell in plan(config)]
    records = [{**r, "ema_decay": ema_decay} for r in run_variant_cells("tasks", jobs, workers)]
    committed = [] if ema_decay is not None else committed_one_step(methods, seeds, tuple(TASKS))
    summaries = []
    for task in TASKS:
        for method in methods:
            intervals = {}
            for variant in dict.fromkeys(("one-step", *variants)):
                source = committed if variant == "one-step" and committed else records
                cells = [r for r in source if r["task"] == task and r["method"] == method and r["variant"] == variant]
                if cells:
                    wins, total = sum(r["successes"] for r in cells), sum(r["episodes"] for r in cells)
                    intervals[variant] = (wins, total, *wilson_interval(wins, total))
            if "one-step" not in intervals:
                continue
            base_low = intervals["one-step"][2]
            for variant, (wins, total, low, high) in intervals.items():
                summaries.append({"part": "tasks", "task": task, "method": method, "variant": variant,
                                  "ema_decay": ema_decay, "seeds": seeds,
                                  "episodes": total, "success": round(wins / total, 3), "ci95": [round(low, 3), round(high, 3)],
                                  "below_one_step": high < base_low})
                print(json.dumps(summaries[-1]), flush=True)
    return records + summaries


def cost(methods: list[str], repeats: int) -> list[dict]:
    import torch

    import stochact
    from stochact.data.collect import collect
    from stochact.data.hdf5 import load_demonstrations

    torch.set_num_threads(1)
    records = []
    with tempfile.TemporaryDirectory() as root:
        path = Path(root) / "reach.hdf5"
        collect("stochact/Reach-v0", 15, seed=0, out=path, env_kwargs={"obs_mode": "state"}, progress=False)
        demos, info = load_demonstrations(path)
        for method in methods:
            for n_obs_steps in (1, 2, 4):
                policy = stochact.make_policy(method, info.observation_space, info.action_space, n_obs_steps=n_obs_steps)
                rates = []
                for _ in range(3):  # the best of three: a shared machine only ever slows a run down
                    start = time.perf_counter()
                    stochact.train(policy, demos, steps=200, batch_size=64, progress=False, episode_index=info.episode_index())
                    rates.append(200 * 64 / (time.perf_counter() - start))
                actor = policy.actor(1)
                generator = torch.Generator().manual_seed(0)
                one = {key: value[:1] for key, value in demos.observations.items()}
                for _ in range(20):  # warm-up
                    actor.act(one, generator)
                times = []
                for _ in range(repeats):
                    start = time.perf_counter()
                    actor.act(one, generator)
                    times.append(time.perf_counter() - start)
                records.append({"part": "cost", "task": "Reach (state)", "method": method, "n_obs_steps": n_obs_steps,
                                "train_samples_per_s": round(max(rates)), "actor_latency_batch1_ms": round(1e3 * float(np.median(times)), 3),
                                "actor_latency_batch1_min_ms": round(1e3 * min(times), 3)})
                print(json.dumps(records[-1]), flush=True)
    return records


STATE_STRATEGIES = ("window", "staggered", "carried", "reset-every-T")


def state(methods: list[str], delay: int, steps: int, subtasks: int = 6) -> list[dict]:
    import torch

    import stochact
    from stochact.data.delayed_cue import answers, delayed_cue
    from stochact.model.recurrent import CarriedContext

    length, period, episodes = delay + 1, delay + 2, 200
    cues = np.random.default_rng(1).choice([-1.0, 1.0], size=(episodes, subtasks)).astype(np.float32)
    observations = np.zeros((subtasks * period, episodes, 2), np.float32)  # (steps, E, obs)
    due = [k * period + delay for k in range(subtasks)]
    for k in range(subtasks):
        observations[k * period, :, 0], observations[due[k], :, 1] = cues[:, k], 1.0
    records = []
    for method in methods:
        task = delayed_cue(seed=0, delay=delay, episodes=episodes)
        policy = stochact.make_policy(method, task.observation_space, task.action_space, seed=0, recurrent="gru",
                                      seq_length=length, trunk_sizes=(32,), feature_dim=16, recurrent_hidden=16)
        stochact.train(policy, task.demonstrations, steps=steps, batch_size=64, progress=False, episode_index=task.episode_index)
        encoder = policy.encoder
        for strategy in STATE_STRATEGIES:
            generator, carried = torch.Generator().manual_seed(0), CarriedContext(encoder, episodes)
            hidden, right = torch.zeros(episodes, encoder.context.hidden_size), []
            with torch.inference_mode():
                for t, frame in enumerate(observations):
                    if strategy == "window":
                        window = observations[np.maximum(np.arange(t - length + 1, t + 1), 0)].swapaxes(0, 1)
                        features = encoder(policy.observation_tensors(window))
                    elif strategy == "staggered":
                        features = carried.features(policy.frame_tensors(frame))
                    else:
                        if strategy == "reset-every-T" and t % length == 0:
                            hidden = torch.zeros_like(hidden)
                        hidden = encoder.context.step(encoder.frame_inputs(policy.frame_tensors(frame)), hidden)
                        features = encoder.trunk(hidden)
                    action = policy.to_model_chunks(policy.head.sample(features, generator))[:, 0, 0]
                    if t in due:
                        right.append(float(np.mean(action == answers(cues[:, due.index(t)]))))
            records.append({"part": "state", "method": method, "strategy": strategy, "seq_length": length, "delay": delay,
                            "subtasks": subtasks, "steps": steps, "success_per_subtask": [round(r, 3) for r in right],
                            "success_rate": round(float(np.mean(right)), 3)})
            print(json.dumps(records[-1]), flush=True)
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("cue", "drive", "tasks", "cost", "state"), required=True)
    parser.add_argument("--methods", default=None, help=f"Comma-separated heads (cue default: {CUE_METHODS}).")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--delay", type=int, default=3, help="cue: steps between the cue and the answer.")
    parser.add_argument("--steps", type=int, default=1000, help="cue, state: training steps.")
    parser.add_argument("--repeats", type=int, default=300, help="cost: timed actor steps per policy.")
    parser.add_argument("--variants", default=",".join(DRIVE_VARIANTS), help=f"drive: some of {', '.join(DRIVE_VARIANTS)}.")
    parser.add_argument("--ema-decay", type=float, default=None,
                        help="tasks: every variant, one-step included, hands back this moving average of its weights.")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, default=None, help="Also write the JSON lines here.")
    args = parser.parse_args()
    if args.part == "cue":
        records = cue((args.methods or CUE_METHODS).split(","), args.seeds, args.delay, args.steps)
    elif args.part == "drive":
        records = drive((args.methods or "autoregressive,variational,joint").split(","), args.seeds, args.workers,
                        args.variants.split(","))
    elif args.part == "tasks":
        records = every_task((args.methods or "autoregressive").split(","), args.seeds, args.workers, args.variants.split(","),
                             args.ema_decay)
    elif args.part == "state":
        records = state((args.methods or "joint,variational,autoregressive").split(","), args.delay, args.steps)
    else:
        records = cost((args.methods or "independent,variational").split(","), args.repeats)
    if args.out is not None:
        from stochact.outputs import write_text

        write_text(args.out, "".join(json.dumps(r) + "\n" for r in records))


if __name__ == "__main__":
    main()

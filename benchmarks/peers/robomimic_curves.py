"""Learning curves of robomimic 0.3.0's own BC policies at robomimic's own budget, under the same wall-clock cap
as `benchmarks/peers/learning_curves.py` gives our heads and LeRobot's.

`benchmarks/peer_robomimic.py` trains robomimic at our heads' budget (3000 steps at batch 64), where its 1e-4
learning rate, tuned for 200k steps, may not have converged. Here robomimic runs as its own recipe has it:
batch 100, learning rate 1e-4 with its (constant) schedule, epochs of 100 steps, 2000 epochs; only the wall clock
stops it. The variants are peer_robomimic's (`bc`, `bc_gmm`, `bc_vae`, ...) and `bc_rnn`, robomimic's
BC-RNN-GMM (its strongest policy on multi-human data), with the settings of `RNN_SETTINGS`.

Each (variant, training seed) run trains through robomimic's own code, as peer_robomimic does (its config,
`SequenceDataset`, `algo_factory`, `run_epoch` + `on_epoch_end`), on learning_curves.py's demonstrations of that
seed. Checkpoints are saved (robomimic's `TrainUtils.save_model`) by the clock, since an epoch's time on a
shared machine varies by a factor of two: after the first epoch that ends past each of `--points` - 1 evenly
spaced moments of the cap, and after the last epoch that the slowest epoch so far says will end inside it, where
the run stops (or at 2000 epochs). A checkpoint's seconds count from the start of the run, data loading and model
construction included. Each checkpoint is loaded with robomimic's `policy_from_checkpoint` and rolled out with
`stochact.evaluation.evaluate` on learning_curves.py's episode seeds (100000 + 1000 x seed on) and success
judgement, one env at a time, `RolloutPolicy.start_episode()` before every episode's first action (BC-RNN's
hidden state).

One JSON line per (variant, training seed, point), in learning_curves.py's schema (side "robomimic"), is printed
and appended to `--results`, so that `learning_curves.py --plot-only` draws robomimic beside the others. Run in
the robomimic venv (robomimic 0.3.0 with this checkout's stochact installed editable):

    MUJOCO_GL=egl OMP_NUM_THREADS=1 /tmp/stochact-robomimic/bin/python benchmarks/peers/robomimic_curves.py \\
        --task stochact/Reach-v0 --env-kwargs '{"obs_mode": "state"}' --demos 15 \\
        --variants bc,bc_gmm,bc_vae,bc_rnn --cap-seconds 600 --points 4 --seeds 1 --episodes 50 --threads 1
    python benchmarks/peers/learning_curves.py --plot-only --task stochact/Reach-v0
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
import learning_curves
import peer_robomimic

RNN_SETTINGS: dict[str, Any] = {
    "algo.rnn.enabled": True,  # BC-RNN: an LSTM reads the observations in sequence (robomimic paper's BC-RNN)
    "algo.rnn.horizon": 10,  # the paper's unroll; at rollout robomimic re-initialises the hidden state every 10 steps
    "train.seq_length": 10,  # training sequences as long as the unroll (bc_config: "should usually match")
    "algo.gmm.enabled": True,  # the paper's BC-RNN on human data (ph, mh) has a GMM head; only machine data drops it
    "algo.actor_layer_dims": (),  # the paper's BC-RNN puts no MLP between the RNN and the GMM head
    "algo.rnn.hidden_dim": 400,  # the paper's size for low-dim observations (1000 for images); bc_config's default
    "algo.rnn.num_layers": 2,  # bc_config's default, which the paper keeps
    "algo.rnn.rnn_type": "LSTM",  # bc_config's default, which the paper keeps
    "train.frame_stack": 1,  # the RNN carries the history; robomimic's BC-RNN configs stack no frames
}
"""robomimic's BC-RNN-GMM as `scripts/generate_paper_configs.py` (`modify_bc_rnn_config_for_dataset`) sets it for
low-dim multi-human data; every other setting is bc_config's default."""
VARIANT_SETTINGS: dict[str, dict[str, Any]] = {
    **{name: {f"algo.{path}": value for path, value in algo.items()} for name, algo in peer_robomimic.VARIANTS.items()},
    "bc_rnn": RNN_SETTINGS,
}
"""Per variant: config path -> value, on top of robomimic's `bc` config."""
ROBOMIMIC_BUDGET = (
    "train.batch_size",
    "train.num_epochs",
    "experiment.epoch_every_n_steps",
    "algo.optim_params.policy.learning_rate.initial",
    "algo.optim_params.policy.learning_rate.epoch_schedule",
    "algo.optim_params.policy.learning_rate.decay_factor",
)
"""Settings kept at robomimic's defaults (peer_robomimic's config puts the first two at our budget)."""


def variant_config(variant: str, dataset: Path, keys: list[str], seed: int, out: Path):
    """peer_robomimic's config (robomimic's `bc` with our data and CPU) at robomimic's own budget, with `variant`'s
    settings; returns it and the settings that matter for learning, each with robomimic's default beside it."""
    from robomimic.config import config_factory

    defaults = config_factory("bc")

    def default(path: str) -> Any:
        return peer_robomimic.config_value(defaults, path)

    steps = default("train.num_epochs") * default("experiment.epoch_every_n_steps")
    config = peer_robomimic.robomimic_config("bc", dataset, keys, steps, seed, out)
    settings = {**{path: default(path) for path in ROBOMIMIC_BUDGET}, **VARIANT_SETTINGS[variant]}
    with config.values_unlocked():
        for path, used in settings.items():
            peer_robomimic.set_config_value(config, path, used)
    changes = {path: {"used": used, "robomimic_default": default(path)} for path, used in settings.items()}
    return config, json.loads(json.dumps(changes))  # tuples as lists, as the JSON line has them


class EpisodePolicy(peer_robomimic.RobomimicPolicy):
    """peer_robomimic's policy with an actor that calls `RolloutPolicy.start_episode()` before each episode's first
    action, as robomimic's own rollouts do: BC-RNN's hidden state and step counter start afresh every episode."""

    def __init__(self, rollout_policy, observation_space, action_space):
        super().__init__(rollout_policy, observation_space, action_space)
        self.episodes_started = 0

    def actor(self, num_envs: int) -> _EpisodeActor:
        if num_envs != 1:
            raise ValueError(f"a robomimic RolloutPolicy keeps one hidden state, so it acts in one env at a time; got {num_envs}")
        return _EpisodeActor(self)


class _EpisodeActor:
    """Starts an episode lazily: `evaluate` resets a slot also after its last episode, which must not count."""

    def __init__(self, owner: EpisodePolicy):
        self.owner, self.new_episode = owner, True

    def act(self, observations, generator=None):
        if self.new_episode:
            self.owner.rollout_policy.start_episode()
            self.owner.episodes_started += 1
            self.new_episode = False
        return self.owner.sample(observations)

    def reset(self, slot: int) -> None:
        self.new_episode = True


def run_variant(variant: str, dataset: Path, work: Path, seed: int, args: argparse.Namespace) -> list[dict[str, Any]]:
    import robomimic
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.train_utils as TrainUtils
    import torch

    from stochact.data.hdf5 import load_demonstrations
    from stochact.evaluation.evaluate import evaluate
    from stochact.outputs import atomic_path

    torch.set_num_threads(args.threads)
    run = work / "robomimic" / variant / f"seed{seed}"
    shutil.rmtree(run, ignore_errors=True)
    run.mkdir(parents=True)
    start = time.perf_counter()
    _, info = load_demonstrations(dataset)
    config, changes = variant_config(variant, dataset, peer_robomimic.obs_keys(info.observation_space), seed, run)
    model, loader, shape_meta = peer_robomimic.build_robomimic(config, info.action_space)
    env_meta = FileUtils.get_env_metadata_from_dataset(str(dataset))
    epoch_times: list[float] = []
    moments = [args.cap_seconds * k / args.points for k in range(1, args.points)]  # checkpoints before the last
    saved: list[tuple[int, float, Path]] = []
    for epoch in range(1, config.train.num_epochs + 1):
        begun = time.perf_counter()
        TrainUtils.run_epoch(model=model, data_loader=loader, epoch=epoch, num_steps=config.experiment.epoch_every_n_steps)
        model.on_epoch_end(epoch)
        epoch_times.append(time.perf_counter() - begun)
        elapsed = time.perf_counter() - start
        if elapsed > args.cap_seconds:
            break  # past the cap: this epoch is not kept
        last = elapsed + max(epoch_times) > args.cap_seconds or epoch == config.train.num_epochs
        if last or (moments and elapsed >= moments[0]):
            moments = [moment for moment in moments if moment > elapsed]
            path = run / f"epoch{epoch:04d}.pth"
            with atomic_path(path, ".pth") as temporary:
                TrainUtils.save_model(model=model, config=config, env_meta=env_meta, shape_meta=shape_meta,
                                      ckpt_path=str(temporary))
            saved.append((epoch, time.perf_counter() - start, path))
        if last:
            break
    base = {"bench": "peers_curves", "side": "robomimic", "method": variant, "seed": seed, "task": args.task,
            "env_kwargs": args.env_kwargs, "demos": len(info.episodes), "cap_s": args.cap_seconds,
            "eval_seed": 100_000 + 1000 * seed, "threads": args.threads, "config": {
                "robomimic": robomimic.__version__, "steps_per_epoch": config.experiment.epoch_every_n_steps,
                "batch_size": config.train.batch_size, "epochs": len(epoch_times),
                "checkpoint_epochs": [epoch for epoch, _, _ in saved],
                "epoch_s_min_max": [round(min(epoch_times), 3), round(max(epoch_times), 3)],
                "epoch_s_mean": round(statistics.mean(epoch_times), 3), "changes": changes}}
    if not saved:
        raise RuntimeError(f"no checkpoint of {variant} fitted in the cap of {args.cap_seconds:g} s "
                           f"(epochs took {[round(s, 1) for s in epoch_times]} s); raise --cap-seconds")
    records = []
    for point, (epoch, seconds, path) in enumerate(saved):
        rollout_policy, _ = FileUtils.policy_from_checkpoint(device=torch.device("cpu"), ckpt_path=str(path))
        policy = EpisodePolicy(rollout_policy, info.observation_space, info.action_space)
        policy.reseed(base["eval_seed"])
        result = evaluate(policy, args.task, args.env_kwargs, episodes=args.episodes, seed=base["eval_seed"],
                          num_envs=1, fidelity=None, diagnostics=None)
        if policy.episodes_started != args.episodes:
            raise RuntimeError(f"start_episode ran {policy.episodes_started} times in {args.episodes} episodes")
        record = learning_curves.point_record(base, point, epoch * config.experiment.epoch_every_n_steps, seconds,
                                              {"successes": result.successes, "episodes": args.episodes})
        records.append({**record, "epoch": epoch, "episodes_started": policy.episodes_started})
        print(json.dumps(records[-1]), flush=True)
    return records


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="stochact/Reach-v0", help="stochact task id")
    parser.add_argument("--env-kwargs", type=json.loads, default={"obs_mode": "state"}, help="the task's env kwargs, JSON")
    parser.add_argument("--demos", type=int, default=15, help="demonstrations per training seed (15 arm, 10 car)")
    parser.add_argument("--variants", default="bc,bc_gmm,bc_vae,bc_rnn", help=f"of {', '.join(VARIANT_SETTINGS)}")
    parser.add_argument("--cap-seconds", type=float, default=600, help="wall-clock cap per (variant, seed) training run")
    parser.add_argument("--points", type=int, default=4, help="checkpoints evaluated per run")
    parser.add_argument("--seeds", type=int, default=1, help="training seeds first-seed .. first-seed + seeds - 1")
    parser.add_argument("--first-seed", type=int, default=0, help="the first training seed (to add seeds to a results file)")
    parser.add_argument("--episodes", type=int, default=50, help="evaluation episodes per checkpoint")
    parser.add_argument("--threads", type=int, default=1, help="torch threads of every training and rollout")
    parser.add_argument("--work", type=Path, default=learning_curves.ROOT / "runs" / "peers_curves",
                        help="datasets (shared with learning_curves.py), runs")
    parser.add_argument("--results", type=Path, default=learning_curves.ROOT / "docs" / "results" / "peers_curves.jsonl")
    args = parser.parse_args()
    args.variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in args.variants if v not in VARIANT_SETTINGS]
    if unknown:
        parser.error(f"unknown --variants {unknown}; known: {', '.join(VARIANT_SETTINGS)}")
    if args.points < 1 or args.seeds < 1 or args.first_seed < 0 or args.episodes < 1 or args.cap_seconds <= 0:
        parser.error("need --points, --seeds, --episodes >= 1, --first-seed >= 0 and --cap-seconds > 0")
    return args


def main() -> None:
    args = parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        dataset = learning_curves.ensure_dataset(args.work, args.task, args.env_kwargs, args.demos, seed)
        for variant in args.variants:
            try:
                records = run_variant(variant, dataset, args.work, seed, args)
            except RuntimeError as err:  # recorded with its reason; the other variants go on
                records = [{"bench": "peers_curves", "side": "robomimic", "method": variant, "seed": seed,
                            "task": args.task, "error": str(err)}]
                print(json.dumps(records[0]), flush=True)
            learning_curves.append_records(args.results, records)


if __name__ == "__main__":
    main()

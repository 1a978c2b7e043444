"""Speed side by side: stochact's heads and LeRobot's policies, timed interleaved on one machine in one run.

Run in the LeRobot venv (docs/peers.md), which also has this checkout's stochact:

    HF_HUB_OFFLINE=1 MUJOCO_GL=egl /tmp/stochact-lerobot/bin/python benchmarks/peers/speed.py \\
        --lerobot-policies act,diffusion --out docs/results/peers_speed.jsonl

The task is Reach from state with 15 demonstrations (collected and exported as `learning_curves.py` does them), so
both sides see the same data and the same features. For every policy it prints, per figure, the median over
interleaved rounds (each round times every policy once, in a fresh order, for about `--round-seconds` of calls:
`timed`, over `bench_core.py`'s `interleaved`), with the smallest and largest round:

- `latency_batch1_ms`: one rollout step through what evaluation calls. Ours: `policy.actor(1).act`, which samples
  a fresh action every step. LeRobot's: `benchmarks/peers/lerobot_rollout.py`'s actor (its pre-processor,
  `select_action`, its post-processor) with its action queue emptied first, so every call predicts a chunk.
- `latency_per_step_ms` (LeRobot's only): one step averaged over a whole queue (`n_action_steps` calls, the first
  of which predicts the chunk), which is what a rollout pays per step on average when the chunk runs open-loop.
- `train_samples_per_s`: training steps at batch 64, each as its trainer runs it. Ours: `stochact.train` for a
  block of steps (sampling the batch included). LeRobot's: its `DataLoader` over the export with the policy's
  `delta_timestamps`, its pre-processor, and `lerobot_train.update_policy` (forward, backward, gradient clipping,
  optimiser and scheduler step), with the optimiser and scheduler its config presets give.

LeRobot's policies are timed twice: with `learning_curves.py`'s scaled-down configs (`LEROBOT_CONFIGS`, what the
learning curves trained) and at LeRobot 0.4.4's defaults (`default`, with only `pretrained_backbone_weights` off,
since it would download). One thread each (`--threads`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]  # the sibling benchmarks: run from anywhere

from bench_core import interleaved, over_rounds
from learning_curves import LEROBOT_CONFIGS, ensure_dataset, export

BATCH_SIZE = 64
TASK = "stochact/Reach-v0"
ENV_KWARGS = {"obs_mode": "state"}


def ours(methods: list[str], demos: Any, info: Any, one: Any, train_steps: int) -> dict[str, dict[str, Any]]:
    """Per method: its timed calls (`latency` on the observation `one`, `train`) on the demonstrations, the policy
    built as `stochact train` builds it."""
    import stochact

    calls = {}
    for method in methods:
        policy = stochact.make_policy(method, info.observation_space, info.action_space, demonstrations=demos)
        stochact.train(policy, demos, steps=1, batch_size=BATCH_SIZE, progress=False)  # fitted normalisation
        actor, generator = policy.actor(1), torch.Generator().manual_seed(0)
        calls[f"stochact {method}"] = {
            "latency": lambda a=actor, g=generator: a.act(one, g),
            "train": lambda p=policy: stochact.train(p, demos, steps=train_steps, batch_size=BATCH_SIZE, progress=False),
            "train_steps": train_steps,
        }
    return calls


class LeRobotTimer:
    """One LeRobot policy, fresh, with what `lerobot-train` builds around it, and the rollout adapter around the same
    weights (saved once, loaded by `lerobot_rollout.LeRobotPolicy` as a trained checkpoint would be)."""

    def __init__(self, policy_type: str, options: dict[str, Any], export_dir: Path, work: Path, one: Any):
        from accelerate import Accelerator
        from lerobot.datasets.factory import resolve_delta_timestamps
        from lerobot.datasets.lerobot_dataset import (
            LeRobotDataset,
            LeRobotDatasetMetadata,
        )
        from lerobot.policies.factory import (
            make_policy,
            make_policy_config,
            make_pre_post_processors,
        )
        from lerobot.utils.logging_utils import AverageMeter, MetricsTracker
        from lerobot_rollout import LeRobotPolicy

        repo_id = f"local/{export_dir.name}"
        meta = LeRobotDatasetMetadata(repo_id, root=export_dir)
        self.config = make_policy_config(policy_type, device="cpu", push_to_hub=False, **options)
        self.policy = make_policy(self.config, ds_meta=meta)
        self.preprocess, postprocess = make_pre_post_processors(self.config, dataset_stats=meta.stats)
        dataset = LeRobotDataset(repo_id, root=export_dir, video_backend="pyav",
                                 delta_timestamps=resolve_delta_timestamps(self.config, meta))
        self.loader = torch.utils.data.DataLoader(dataset, batch_size=BATCH_SIZE, shuffle=True, num_workers=0,
                                                  drop_last=True)
        self.batches = iter(())
        optimizer = self.config.get_optimizer_preset()
        self.optimizer, self.grad_clip_norm = optimizer.build(self.policy.get_optim_params()), optimizer.grad_clip_norm
        scheduler = self.config.get_scheduler_preset()
        self.scheduler = scheduler.build(self.optimizer, 100_000) if scheduler is not None else None
        self.accelerator = Accelerator(cpu=True)
        self.tracker = MetricsTracker(BATCH_SIZE, 1, 1, {name: AverageMeter(name) for name in
                                                         ("loss", "grad_norm", "lr", "update_s", "dataloading_s")})
        self.parameters = sum(p.numel() for p in self.policy.parameters())

        saved = Path(tempfile.mkdtemp(prefix=f"{policy_type}-", dir=work))
        self.policy.save_pretrained(saved)
        self.preprocess.save_pretrained(saved)
        postprocess.save_pretrained(saved)
        self.rollout = LeRobotPolicy(saved, export_dir)
        self.actor, self.one = self.rollout.actor(1), one

    def batch(self) -> dict[str, Any]:
        try:
            return next(self.batches)
        except StopIteration:
            self.batches = iter(self.loader)
            return next(self.batches)

    def train_step(self) -> None:
        from lerobot.scripts.lerobot_train import update_policy

        update_policy(self.tracker, self.policy, self.preprocess(self.batch()), self.optimizer, self.grad_clip_norm,
                      accelerator=self.accelerator, lr_scheduler=self.scheduler)

    def first_step(self) -> None:
        """A step that predicts a chunk: the queue emptied first."""
        self.actor.reset(0)
        self.actor.act(self.one)

    def queue(self) -> None:
        """A whole queue: `n_action_steps` calls, the first predicting the chunk."""
        self.actor.reset(0)
        for _ in range(self.config.n_action_steps):
            self.actor.act(self.one)


def lerobot(policies: list[str], export_dir: Path, work: Path, one: Any) -> tuple[dict[str, dict[str, Any]], list[dict[str, Any]]]:
    """Per LeRobot policy and config (scaled down, LeRobot's default): its timed calls, and what it is."""
    calls, described = {}, []
    for policy_type in policies:
        for variant in ("scaled", "default"):
            if variant == "scaled":
                changes = {name: used for name, (used, _) in LEROBOT_CONFIGS[policy_type].items()}
            else:  # LeRobot's own config; offline, ACT's backbone starts untrained as in the scaled one
                changes = {"pretrained_backbone_weights": None} if policy_type == "act" else {}
            timer = LeRobotTimer(policy_type, changes, export_dir, work, one)
            name = f"lerobot {policy_type} ({variant})"
            calls[name] = {"latency": timer.first_step, "queue": timer.queue, "train": timer.train_step,
                           "train_steps": 1, "n_action_steps": timer.config.n_action_steps}
            described.append({"policy": name, "options": changes, "parameters": timer.parameters,
                              "n_action_steps": timer.config.n_action_steps,
                              "n_obs_steps": getattr(timer.config, "n_obs_steps", 1)})
    return calls, described


def timed(calls: dict[str, Any], rounds: int, round_seconds: float, rng: np.random.Generator) -> dict[str, list[float]]:
    """Seconds per call of every entry in every round, interleaved (`bench_core.interleaved`). The policies differ by
    five orders of magnitude, so each round calls an entry as often as fits in about `round_seconds` (from one
    untimed call first, which also warms it up) and divides its time by that count."""
    repeated, counts = {}, {}
    for name, call in calls.items():
        start = time.perf_counter()
        call()
        counts[name] = max(1, int(round_seconds / max(time.perf_counter() - start, 1e-9)))
        repeated[name] = lambda call=call, count=counts[name]: [call() for _ in range(count)]
    seconds = interleaved(repeated, rounds, 1, rng, warm_up=False)
    return {name: [s / counts[name] for s in per_round] for name, per_round in seconds.items()}


def first_observation(observations: Any) -> Any:
    """The demonstrations' first observation as a batch of one: what an env step hands both sides."""
    if isinstance(observations, dict):
        return {key: value[:1] for key, value in observations.items()}
    return observations[:1]


def main() -> None:
    import stochact
    from stochact.data.hdf5 import load_demonstrations

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default=None, help="Comma-separated stochact heads (default: every one).")
    parser.add_argument("--lerobot-policies", default="act,diffusion")
    parser.add_argument("--rounds", type=int, default=5, help="Interleaved rounds; figures are their medians.")
    parser.add_argument("--round-seconds", type=float, default=0.3,
                        help="About how long each policy's calls take per round (at least one call).")
    parser.add_argument("--train-rounds", type=int, default=3, help="Interleaved training rounds.")
    parser.add_argument("--our-train-steps", type=int, default=100, help="Our training steps per timed call.")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None, help="Also write the JSON lines here.")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    records: list[dict[str, Any]] = []

    def emit(**record: Any) -> None:
        records.append(record)
        print(json.dumps(record), flush=True)

    with tempfile.TemporaryDirectory() as root:
        work = Path(root)
        dataset = ensure_dataset(work, TASK, ENV_KWARGS, 15, 0)
        export_dir = export(dataset, "reach the target")
        demos, info = load_demonstrations(dataset)
        one = first_observation(demos.observations)
        methods = args.methods.split(",") if args.methods is not None else list(stochact.methods())
        timers = ours([m for m in methods if m], demos, info, one, args.our_train_steps)
        lerobot_calls, described = lerobot([p for p in args.lerobot_policies.split(",") if p], export_dir, work, one)
        timers.update(lerobot_calls)
        for entry in described:
            emit(figure="lerobot_config", **entry)
        common = {"task": f"{TASK} {json.dumps(ENV_KWARGS)}", "threads": args.threads, "torch": torch.__version__,
                  "cpus": os.cpu_count()}
        started = time.time()
        latency = timed({n: t["latency"] for n, t in timers.items()}, args.rounds, args.round_seconds, rng)
        per_queue = timed({n: t["queue"] for n, t in timers.items() if "queue" in t}, args.rounds, args.round_seconds, rng)
        train = timed({n: t["train"] for n, t in timers.items()}, args.train_rounds, args.round_seconds, rng)
        for name, timer in timers.items():
            emit(figure="latency_batch1_ms", policy=name, **over_rounds([s * 1e3 for s in latency[name]]), **common)
            if name in per_queue:
                steps = timer["n_action_steps"]
                emit(figure="latency_per_step_ms", policy=name, n_action_steps=steps,
                     **over_rounds([s * 1e3 / steps for s in per_queue[name]]), **common)
            rates = [timer["train_steps"] * BATCH_SIZE / s for s in train[name]]
            emit(figure="train_samples_per_s", policy=name, **over_rounds(rates, 1), **common)
        emit(figure="timing_seconds", value=round(time.time() - started, 1),
             load_average_1min=round(os.getloadavg()[0], 2), **common)
    if args.out is not None:
        from stochact.outputs import write_text

        write_text(args.out, "".join(json.dumps(r) + "\n" for r in records))


if __name__ == "__main__":
    main()

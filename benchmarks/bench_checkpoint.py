"""What checkpoints cost: training time with `checkpoint_dir` against without, on one CPU thread.

    python benchmarks/bench_checkpoint.py [--steps 2000] [--methods autoregressive gan]

Vector observations (16 dims) and the arm's MultiDiscrete([3, 3, 3, 2]) actions with the default networks: the
cheapest training steps, so the largest relative overhead (an image policy's step costs ~20x more). Prints one JSON
line per method: the seconds per training step and per checkpoint (median of repeated saves), the measured overhead
of a run at `DEFAULT_CHECKPOINT_EVERY`, and the overhead the per-save time implies at other intervals.
Target: <= 5% at the default interval.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces

import stochact
from stochact.training import checkpoint
from stochact.training.loop import make_optimizers

OBSERVATIONS = spaces.Box(-1.0, 1.0, (16,), np.float32)
ACTIONS = spaces.MultiDiscrete([3, 3, 3, 2])
INTERVALS = (50, 100, 250, 500, 1000)


def _timed_training(method: str, demos: stochact.Demonstrations, steps: int, run_dir: Path | None) -> float:
    policy = stochact.make_policy(method, OBSERVATIONS, ACTIONS, demonstrations=demos)
    start = time.perf_counter()
    stochact.train(policy, demos, steps=steps, progress=False, checkpoint_dir=run_dir)
    return time.perf_counter() - start


def _save_seconds(method: str, run_dir: Path, repeats: int = 10) -> float:
    policy = stochact.make_policy(method, OBSERVATIONS, ACTIONS)
    optimizers = make_optimizers(policy, 1e-3)
    batches = torch.Generator().manual_seed(0)
    history = [{"step": s, "loss": 1.0} for s in range(0, 5000, 50)]  # a long run's log travels in each checkpoint
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        checkpoint.save(run_dir, policy, optimizers, batches, checkpoint.Progress(1, history), {"method": method})
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--methods", nargs="+", default=["autoregressive", "gan"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    demos = stochact.Demonstrations(
        rng.uniform(-1, 1, (2000, 16)).astype(np.float32), rng.integers(0, ACTIONS.nvec, (2000, len(ACTIONS.nvec)))
    )
    for method in args.methods:
        with tempfile.TemporaryDirectory() as tmp:
            save_s = _save_seconds(method, Path(tmp) / "saves")
            # Alternate the two variants so that machine load drifts affect both alike.
            plain, checkpointed = [], []
            for repeat in range(2):
                plain.append(_timed_training(method, demos, args.steps, None))
                checkpointed.append(_timed_training(method, demos, args.steps, Path(tmp) / f"run{repeat}"))
        step_s = min(plain) / args.steps
        print(json.dumps({
            "method": method, "steps": args.steps, "step_ms": round(1e3 * step_s, 3), "checkpoint_ms": round(1e3 * save_s, 2),
            "default_every": checkpoint.DEFAULT_CHECKPOINT_EVERY,
            "measured_overhead_pct": round(100 * (min(checkpointed) / min(plain) - 1), 2),
            "implied_overhead_pct": {every: round(100 * save_s / (every * step_s), 2) for every in INTERVALS},
        }), flush=True)


if __name__ == "__main__":
    main()

"""Does keeping the best checkpoint by validation loss undo the late collapse on PickPlace?

The full reproduction trained the arm policies for 5000 steps and saw some collapse after 3000 (PickPlace,
autoregressive seed 0: 96% at 3000 steps, 6% at 5000; docs/results/README.md). This trains the same cells as
`stochact reproduce` (15 state demonstrations per seed, the seed's demonstration and evaluation seeds) with
`ValidationConfig()`'s held-out episodes, then rolls out both the last and the best-by-validation policy.
Prints one JSON line per seed.

    PYTHONPATH=src OMP_NUM_THREADS=1 python benchmarks/bench_model_selection.py --seeds 0 1 --episodes 20
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

import stochact
from stochact.data.hdf5 import load_demonstrations
from stochact.evaluation.evaluate import evaluate
from stochact.experiments.reproduce import ReproduceConfig, ensure_dataset, plan
from stochact.training.validation import ValidationConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="PickPlace")
    parser.add_argument("--method", default="autoregressive")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_model_selection"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = ReproduceConfig(
        tasks=(args.task,), methods=(args.method,), seeds=max(args.seeds) + 1, episodes=args.episodes, steps=args.steps,
        out=args.out, workers=1,
    )
    validation = ValidationConfig()
    for cell in plan(config):
        if cell.seed not in args.seeds:
            continue
        demos, info = load_demonstrations(ensure_dataset(args.out, cell))
        run_dir = args.out / "runs" / f"{cell.task}-{cell.method}-seed{cell.seed}"
        policy = stochact.make_policy(cell.method, info.observation_space, info.action_space, seed=cell.seed, demonstrations=demos,
                                     **cell.policy_kwargs)
        start = time.perf_counter()
        history = stochact.train(
            policy, demos, steps=cell.steps, seed=cell.seed, progress=False, episode_index=info.episode_index(),
            validation=validation, checkpoint_dir=run_dir, log_path=run_dir / "metrics.jsonl",
        )
        train_s = time.perf_counter() - start
        best = json.loads((run_dir / "best" / "best.json").read_text())
        successes = {
            name: evaluate(candidate, cell.env_id, cell.env_kwargs, cell.episodes, seed=cell.eval_seed, num_envs=1, fidelity=None).success_rate
            for name, candidate in (("last", policy), ("best", stochact.load_policy(run_dir / "best")))
        }
        val_losses = {r["step"]: round(r["val_loss"], 4) for r in history if "val_loss" in r}
        print(json.dumps({
            "task": cell.task, "method": cell.method, "seed": cell.seed, "steps": cell.steps, "demos": cell.demos,
            "held_out_fraction": validation.fraction, "episodes": cell.episodes, "best_step": best["step"],
            "success_best": successes["best"], "success_last": successes["last"], "train_s": round(train_s, 1),
            "val_loss": val_losses,
        }), flush=True)


if __name__ == "__main__":
    main()

"""The weight average's effect, cell by cell: one training run, scored with its last step's weights and with their
moving average.

    python benchmarks/bench_weight_average.py --data runs/image [--tasks PickPlace,PushPen] [--methods autoregressive]

Each cell is a `stochact reproduce --arm-obs image` cell: the same demonstrations (read from, or collected into,
DATA/data/ as the reproduction does), training seed, steps, policy options and held-out episode seeds. Averaging the
weights leaves the training run as it is, so one run gives both policies, and the averaged one is the policy the
reproduction's cell trains with `image_ema_decay` (`stochact.training.averaging`). One JSON line per cell, then one per
(task, method) with the pooled success of both and their 95% Wilson intervals.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import copy
import json
import multiprocessing
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def score_cell(data: Path, cell, decay: float) -> dict:
    """Train the cell once, folding each step's weights into a `WeightAverage`; evaluate both policies."""
    import torch

    import stochact
    from stochact.training.averaging import WeightAverage
    from stochact.data.hdf5 import load_demonstrations
    from stochact.evaluation.evaluate import evaluate
    from stochact.experiments.reproduce import ensure_dataset

    torch.set_num_threads(1)
    demos, info = load_demonstrations(ensure_dataset(data, cell))
    policy = stochact.make_policy(cell.method, info.observation_space, info.action_space, seed=cell.seed, demonstrations=demos,
                                 **cell.policy_kwargs)
    step, averages = policy.head.training_step, []

    def training_step(*args, **kwargs):
        metrics = step(*args, **kwargs)
        if not averages:  # the first step comes after `train` fitted the normalisation, which the copy must carry
            averages.append(WeightAverage(policy, decay))
        averages[0].update(policy)
        return metrics

    policy.head.training_step = training_step
    stochact.train(policy, demos, steps=cell.steps, seed=cell.seed, progress=False, episode_index=info.episode_index())
    averaged = copy.deepcopy(policy)
    averages[0].copy_to(averaged)
    rates = {}
    for name, candidate in (("last", policy), ("average", averaged)):
        result = evaluate(candidate, cell.env_id, cell.env_kwargs, episodes=cell.episodes, seed=cell.eval_seed, num_envs=1)
        rates[name] = result.successes
    return {"task": cell.task, "method": cell.method, "seed": cell.seed, "episodes": cell.episodes, "decay": decay,
            "successes_last": rates["last"], "successes_average": rates["average"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("runs/image"), help="A reproduction folder whose data/ to use.")
    parser.add_argument("--tasks", default="Reach,PushPen,PickPlace")
    parser.add_argument("--methods", default="autoregressive,variational")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--decay", type=float, default=None, help="default: the reproduction's image_ema_decay")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()

    from stochact.evaluation.evaluate import wilson_interval
    from stochact.experiments.reproduce import ReproduceConfig, plan

    config = ReproduceConfig(
        tasks=tuple(args.tasks.split(",")), methods=tuple(args.methods.split(",")), seeds=args.seeds,
        episodes=args.episodes, arm_obs="image", image_ema_decay=None, out=args.data,
    )
    decay = args.decay if args.decay is not None else ReproduceConfig.image_ema_decay
    cells = plan(config)
    records = []
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
        for record in pool.map(score_cell, [args.data] * len(cells), cells, [decay] * len(cells)):
            print(json.dumps(record), flush=True)
            records.append(record)
    for task in config.tasks:
        for method in config.methods:
            mine = [r for r in records if (r["task"], r["method"]) == (task, method)]
            trials = sum(r["episodes"] for r in mine)
            pooled = {"task": task, "method": method, "seeds": len(mine), "episodes": trials, "decay": decay}
            for name in ("last", "average"):
                successes = sum(r[f"successes_{name}"] for r in mine)
                pooled[name] = round(successes / trials, 3)
                pooled[f"{name}_ci95"] = [round(bound, 3) for bound in wilson_interval(successes, trials)]
                pooled[f"{name}_per_seed"] = [r[f"successes_{name}"] / r["episodes"] for r in mine]
            print(json.dumps(pooled), flush=True)


if __name__ == "__main__":
    main()

"""A reproduction's trained policies, scored again on many fresh episodes: how much of a cell's figure is the luck of
its 50 held-out layouts.

    python benchmarks/bench_more_episodes.py runs/image --task Reach [--methods independent,variational] [--episodes 1000]

Each cell under RUN/cells/TASK/<method>/seed<N> keeps its trained policy; this runs it on EPISODES new layouts, with
reset seeds FRESH_SEED + SEED_SPACING * N onwards (far from the demonstrations' and the held-out evaluation's). Two
methods whose pooled figures overlap at 3 x 50 episodes may be level or one of them may be ahead; at 3 x 1000 the
interval is about a point wide on each side, and what is left of the difference is the training runs'. One JSON line
per cell, then one per method with its pooled success and 95% Wilson interval beside the reproduction's own.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import multiprocessing
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

FRESH_SEED = 1_000_000
SEED_SPACING = 100_000
"""Reset seeds of training seed N's episodes start at FRESH_SEED + SEED_SPACING * N, so no two cells share one."""


def score_cell(cell_dir: Path, episodes: int) -> dict:
    import torch

    import stochact
    from stochact.evaluation.evaluate import evaluate

    torch.set_num_threads(1)
    cell = json.loads((cell_dir / "cell.json").read_text())
    held_out = json.loads((cell_dir / "eval.json").read_text())
    policy = stochact.load_policy(cell_dir / "policy")
    seed = FRESH_SEED + SEED_SPACING * cell["seed"]
    result = evaluate(policy, cell["env_id"], cell["env_kwargs"], episodes=episodes, seed=seed, num_envs=1)
    return {"task": cell["task"], "method": cell["method"], "seed": cell["seed"], "episodes": episodes,
            "first_reset_seed": seed, "successes": result.successes, "failures": result.failures,
            "held_out_successes": held_out["successes"], "held_out_episodes": held_out["episodes"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="A `stochact reproduce --out` folder.")
    parser.add_argument("--task", default="Reach")
    parser.add_argument("--methods", default=None, help="Comma-separated; default: every method the run trained.")
    parser.add_argument("--episodes", type=int, default=1000, help="Fresh episodes per cell.")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    if not 1 <= args.episodes <= SEED_SPACING:
        raise SystemExit(f"--episodes must be in [1, {SEED_SPACING}] (the reset seeds per cell), got {args.episodes}")

    from stochact.evaluation.evaluate import wilson_interval

    methods = args.methods.split(",") if args.methods else None
    cells = [d for d in sorted((args.run / "cells" / args.task).glob("*/seed*"))
             if (d / "eval.json").is_file() and (methods is None or d.parent.name in methods)]
    if not cells:
        raise SystemExit(f"no evaluated cells under {args.run / 'cells' / args.task}")
    records = []
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers, mp_context=context) as pool:
        for record in pool.map(score_cell, cells, [args.episodes] * len(cells)):
            print(json.dumps(record), flush=True)
            records.append(record)
    for method in dict.fromkeys(r["method"] for r in records):
        mine = [r for r in records if r["method"] == method]
        pooled = {"task": args.task, "method": method, "seeds": len(mine)}
        for name, successes, trials in (
            ("fresh", "successes", "episodes"), ("held_out", "held_out_successes", "held_out_episodes")
        ):
            hits, total = sum(r[successes] for r in mine), sum(r[trials] for r in mine)
            pooled[f"{name}_episodes"] = total
            pooled[name] = round(hits / total, 3)
            pooled[f"{name}_ci95"] = [round(bound, 3) for bound in wilson_interval(hits, total)]
        print(json.dumps(pooled), flush=True)


if __name__ == "__main__":
    main()

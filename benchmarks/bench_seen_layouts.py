"""Seen against unseen layouts: every trained cell of a `stochact reproduce` run, replayed on its own demonstrations'.

    python benchmarks/bench_seen_layouts.py runs/image --task PickPlace

For each cell under RUN/cells/TASK/<method>/seed<N> it loads the policy and runs one episode on every layout (env reset
seed) that the cell's demonstrations were recorded on (RUN/data/TASK-seed<N>.hdf5). It prints one JSON line per cell:
the successes there beside the held-out success in the cell's eval.json. A policy that succeeds on the layouts it was
shown and fails on new ones has fitted those layouts rather than learned to read the scene.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="A `stochact reproduce --out` folder.")
    parser.add_argument("--task", default="PickPlace")
    args = parser.parse_args()

    import torch

    torch.set_num_threads(1)
    import stochact
    from stochact.data.hdf5 import load_demonstrations
    from stochact.evaluation.evaluate import evaluate

    cells = sorted((args.run / "cells" / args.task).glob("*/seed*"))
    if not cells:
        raise SystemExit(f"no cells under {args.run / 'cells' / args.task}")
    for cell_dir in cells:
        cell = json.loads((cell_dir / "cell.json").read_text())
        held_out = json.loads((cell_dir / "eval.json").read_text())
        _, info = load_demonstrations(args.run / "data" / f"{args.task}-seed{cell['seed']}.hdf5")
        policy = stochact.load_policy(cell_dir / "policy")
        seeds = [episode.seed for episode in info.episodes]
        wins = sum(
            evaluate(policy, cell["env_id"], cell["env_kwargs"], episodes=1, seed=seed, num_envs=1, fidelity=None).successes
            for seed in seeds
        )
        print(json.dumps({
            "task": args.task, "method": cell["method"], "seed": cell["seed"], "steps": cell["steps"],
            "env_kwargs": cell["env_kwargs"], "policy_kwargs": cell["policy_kwargs"],
            "seen_layouts": {"successes": wins, "episodes": len(seeds)},
            "held_out_layouts": {"successes": held_out["successes"], "episodes": held_out["episodes"]},
        }), flush=True)


if __name__ == "__main__":
    main()

"""Where PickPlace fails: at the grasp or at the release. Every PickPlace cell of a `stochact reproduce` run, replayed.

    python benchmarks/bench_pick_offsets.py runs/image --episodes 30

The env reports a cuboid let go outside the hollow as `misplaced`, whatever the cause. The tool places by where it
stands, so a cuboid held off centre lands off the hollow, however exactly the tool lines up there. For each cell
under RUN/cells/PickPlace/<method>/seed<N> this runs the policy on the cell's held-out episode seeds. It notes, at
the first step both fingers hold the cuboid, where the cuboid sits between them, and it splits the failures into
grasps off centre (by more than half a grid step) and the rest by the env's reason. One JSON line per cell; the
rollouts draw their own actions, so their success rate is near the cell's eval.json, not equal to it.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

OFF_CENTRE = 0.005
"""Offset (m) of the held cuboid from the tool beyond which a grasp counts as off centre (half a grid step)."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="A `stochact reproduce --out` folder.")
    parser.add_argument("--episodes", type=int, default=30, help="Held-out episodes per cell.")
    args = parser.parse_args()

    import gymnasium
    import numpy as np
    import torch

    torch.set_num_threads(1)
    import stochact
    from stochact.experiments.reproduce import Cell

    cells = sorted((args.run / "cells" / "PickPlace").glob("*/seed*"))
    if not cells:
        raise SystemExit(f"no cells under {args.run / 'cells' / 'PickPlace'}")
    for cell_dir in cells:
        cell = json.loads((cell_dir / "cell.json").read_text())
        policy = stochact.load_policy(cell_dir / "policy")
        env = gymnasium.make(cell["env_id"], **cell["env_kwargs"])
        task = env.unwrapped
        draws = torch.Generator().manual_seed(cell["seed"])
        outcomes: collections.Counter[str] = collections.Counter()
        grasps: collections.Counter[str] = collections.Counter()
        first_seed = Cell(**{field.name: cell[field.name] for field in dataclasses.fields(Cell) if field.name in cell}).eval_seed
        for episode in range(args.episodes):
            obs, _ = env.reset(seed=first_seed + episode)
            grasp = None
            done, info = False, {}
            while not done:
                action = policy.sample({key: value[None] for key, value in obs.items()}, generator=draws)[0]
                obs, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
                if grasp is None and task.holding():
                    grasp = (task.cube_pos - task.ee_pos)[:2]
            centred = grasp is not None and bool(np.all(np.abs(grasp) <= OFF_CENTRE))
            if grasp is not None:
                grasps["centred" if centred else "off centre"] += 1
            if info["is_success"]:
                outcomes["success"] += 1
            elif grasp is not None and not centred:
                outcomes["grasped off centre"] += 1
            else:
                outcomes[info["failure"] or "timeout"] += 1
        env.close()
        held_out = json.loads((cell_dir / "eval.json").read_text())
        print(json.dumps({
            "method": cell["method"], "seed": cell["seed"], "episodes": args.episodes,
            "env_kwargs": cell["env_kwargs"], "policy_kwargs": cell["policy_kwargs"],
            "outcomes": dict(outcomes.most_common()), "grasps": dict(grasps),
            "eval_success": held_out["successes"] / held_out["episodes"],
        }), flush=True)


if __name__ == "__main__":
    main()

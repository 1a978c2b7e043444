"""Every head on third-party tasks with demonstrations nobody here tuned the heads for: Gymnasium-Robotics Fetch.

    python benchmarks/bench_external.py                       # 2 tasks x 4 methods x 3 seeds x 50 episodes
    python benchmarks/bench_external.py --seeds 1 --episodes 10 --methods deterministic,autoregressive
    python benchmarks/bench_external.py --policy-kwargs '{"chunk_size": 4}'   # action chunks of 4, all executed
    python benchmarks/bench_external.py --velocities                     # Fetch's full observation
    python benchmarks/bench_external.py --push-split 0.09                # Push's routes part next to the block
    python benchmarks/bench_external.py --pick-overshoot 0.5             # PickAndPlace's grasp sometimes slides past

Needs the `robotics` extra (gymnasium-robotics pins mujoco < 3.4: use its own virtual environment). Per task it
records `--demos` demonstrations with the task's scripted demonstrator (`stochact.experts.fetch`), trains every
method on them with the library's defaults, and evaluates each policy on held-out episode seeds. Prints one JSON line
per (task, method, seed) cell, then one per (task, method) with the success pooled over seeds and its 95% Wilson
interval.

By default the policies do not see the 11 velocity entries of Fetch's observation (`WITHOUT_VELOCITIES`): with them,
the likelihood heads learned that a gripper at rest has arrived, and once they drew a stop they stayed (docs/results/README.md,
"Why the velocities are hidden").
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from functools import partial
from pathlib import Path

TASKS = ("gymnasium_robotics:FetchPickAndPlace-v4", "gymnasium_robotics:FetchPush-v4")
METHODS = ("deterministic", "independent", "autoregressive", "variational")
EVAL_SEED = 10_000
"""Evaluation episodes use seeds from here on, never a demonstration's."""
DEMOS = 50
"""Demonstrations per task, all from episode seeds 0, 1, ..."""
STEPS = 3000
"""Adam steps per training run."""
WITHOUT_VELOCITIES = {"ignore": ["observation[14:25]"]}
"""Policy options that hide the block's linear and angular velocity, the gripper's and the fingers' (entries 14-24 of
Fetch's `observation`): velocity says what the last action was, and a policy that reads it copies it."""


def demonstrator_options(task: str, push_split: float, pick_overshoot: float) -> dict[str, float]:
    """The settings that differ from the task's default demonstrator: Push's routes share a head-on approach down to
    `push_split` (m) from the block; PickAndPlace slides past the block instead of closing on it with probability
    `pick_overshoot`."""
    options = {"SPLIT_DISTANCE": push_split} if task.endswith("FetchPush-v4") else {"OVERSHOOT": pick_overshoot}
    return {name: value for name, value in options.items() if value}


def run_cell(
    dataset: str, task: str, method: str, seed: int, steps: int, episodes: int, overrides: dict, expert_options: dict
) -> dict:
    import torch

    torch.set_num_threads(1)
    import stochact
    from stochact.data.hdf5 import load_demonstrations
    from stochact.evaluation.evaluate import FidelityConfig, evaluate

    demos, info = load_demonstrations(dataset)
    allowed = stochact.policy_options(method)
    kwargs = {k: v for k, v in overrides.items() if k in allowed}
    policy = stochact.make_policy(method, info.observation_space, info.action_space, seed=seed, demonstrations=demos, **kwargs)
    start = time.perf_counter()
    stochact.train(policy, demos, steps=steps, seed=seed, progress=False, episode_index=info.episode_index())
    train_s = time.perf_counter() - start
    result = evaluate(
        policy, task, episodes=episodes, seed=EVAL_SEED + 1000 * seed, num_envs=1,
        fidelity=FidelityConfig(episodes=1, samples=64, max_states=30),
        expert_fn=partial(stochact.make_expert, options=expert_options),
    )
    fidelity = result.fidelity
    return {
        "task": task, "method": method, "seed": seed, "steps": steps, "policy_kwargs": kwargs, "successes": result.successes, "episodes": episodes,
        "success_rate": result.success_rate, "failures": result.failures, "train_s": round(train_s, 1),
        "energy_distance": None if fidelity is None else round(fidelity.mean, 4),
        "energy_distance_floor": None if fidelity is None else round(fidelity.floor, 4),
        "off_support": None if fidelity is None else round(fidelity.off_support_rate, 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--demos", type=int, default=DEMOS)
    parser.add_argument("--steps", type=int, default=STEPS)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--policy-kwargs", default="{}", help="JSON overrides for make_policy, applied where a method has them.")
    parser.add_argument("--velocities", action="store_true", help="Let the policies see Fetch's velocity entries.")
    parser.add_argument("--push-split", type=float, default=0.0,
                        help="PushExpert.SPLIT_DISTANCE (m): the Push routes share a head-on approach down to it.")
    parser.add_argument("--pick-overshoot", type=float, default=0.0,
                        help="PickAndPlaceExpert.OVERSHOOT: how often a grasp slides past the block first.")
    parser.add_argument("--out", type=Path, default=None, help="Also write the JSON lines here.")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from stochact.data.collect import collect
    from stochact.evaluation.evaluate import wilson_interval

    lines = []

    def emit(record: dict) -> None:
        print(json.dumps(record), flush=True)
        lines.append(record)

    with tempfile.TemporaryDirectory() as tmp:
        jobs = []
        for task in args.tasks.split(","):
            dataset = Path(tmp) / f"{task.split(':')[-1]}.hdf5"
            options = demonstrator_options(task, args.push_split, args.pick_overshoot)
            summary = collect(task, args.demos, seed=0, out=dataset, progress=False, expert_options=options)
            emit({"task": task, "demonstrations": summary.episodes, "samples": summary.samples,
                  "demonstrator_success": summary.successes / summary.episodes, "push_split": args.push_split,
                  "pick_overshoot": args.pick_overshoot})
            overrides = {**({} if args.velocities else WITHOUT_VELOCITIES), **json.loads(args.policy_kwargs)}
            jobs += [(str(dataset), task, m, s, args.steps, args.episodes, overrides, options)
                     for m in args.methods.split(",") for s in range(args.seeds)]
        start = time.perf_counter()
        with ProcessPoolExecutor(args.workers) as pool:
            cells = []
            for future in as_completed([pool.submit(run_cell, *job) for job in jobs]):
                cells.append(future.result())
                emit(cells[-1])
    for task in args.tasks.split(","):
        for method in args.methods.split(","):
            mine = sorted((c for c in cells if c["task"] == task and c["method"] == method), key=lambda c: c["seed"])
            wins, total = sum(c["successes"] for c in mine), sum(c["episodes"] for c in mine)
            low, high = wilson_interval(wins, total)
            emit({"task": task, "method": method, "success": round(wins / total, 3), "ci95": [round(low, 3), round(high, 3)],
                  "per_seed": [c["success_rate"] for c in mine],
                  "off_support": round(sum(c["off_support"] or 0 for c in mine) / len(mine), 4),
                  "train_s": round(sum(c["train_s"] for c in mine) / len(mine), 1)})
    emit({"wall_s": round(time.perf_counter() - start, 1)})
    if args.out is not None:
        args.out.write_text("".join(json.dumps(line) + "\n" for line in lines))


if __name__ == "__main__":
    main()

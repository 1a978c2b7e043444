"""Arm tasks: step time (image and state observations) and demonstrator vs independent-marginal success.

One JSON line per figure. Run from the repository root:

    OMP_NUM_THREADS=1 python benchmarks/bench_arm_envs.py [--episodes 200] [--tasks Reach PushPen]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium
import numpy as np

import stochact.envs  # noqa: F401  (registers the tasks)
from stochact.experts import make_expert


def marginal_action(table: dict[tuple, float], nvec: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action whose dimensions are drawn independently from the table's per-dimension marginals."""
    actions = np.array(list(table))
    probs = np.array(list(table.values()))
    return np.array(
        [rng.choice(k, p=np.bincount(actions[:, d], weights=probs, minlength=k)) for d, k in enumerate(nvec)]
    )


def step_time(task: str, obs_mode: str, steps: int = 300) -> dict:
    """Median wall time of env.step under the demonstrator (resets excluded), one core."""
    env = gymnasium.make(task, obs_mode=obs_mode)
    expert = make_expert(env, seed=0)
    env.reset(seed=0)
    times = []
    episode = 0
    while len(times) < steps:
        action = expert.act()
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        times.append(time.perf_counter() - t0)
        if terminated or truncated:
            episode += 1
            env.reset(seed=episode)
            expert.reset()
    env.close()
    return {
        "figure": "step_time_ms", "task": task, "obs_mode": obs_mode,
        "image_size": 150 if obs_mode == "image" else None,
        "median": round(1e3 * float(np.median(times)), 3), "p90": round(1e3 * float(np.percentile(times, 90)), 3),
        "steps": steps,
    }


def success(task: str, episodes: int, controller: str) -> dict:
    env = gymnasium.make(task, obs_mode="state")
    expert = make_expert(env, seed=0)
    rng = np.random.default_rng(12345)
    outcomes, modes, lengths = {}, {}, []
    wins = 0
    for ep in range(episodes):
        env.reset(seed=ep)
        expert.reset()
        for t in range(10_000):
            if controller == "expert":
                action = expert.act()
            else:
                action = marginal_action(expert.action_distribution(), env.action_space.nvec, rng)
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        wins += info["is_success"]
        reason = "success" if info["is_success"] else (info["failure"] or "timeout")
        outcomes[reason] = outcomes.get(reason, 0) + 1
        modes[str(info["mode"])] = modes.get(str(info["mode"]), 0) + 1
        lengths.append(t + 1)
    env.close()
    return {
        "figure": "success_rate", "task": task, "controller": controller, "episodes": episodes,
        "success": wins / episodes, "outcomes": outcomes, "modes": modes,
        "mean_steps": round(float(np.mean(lengths)), 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--tasks", nargs="+", default=["Reach", "PushPen", "PickPlace"])
    args = parser.parse_args()
    for name in args.tasks:
        task = f"stochact/{name}-v0"
        for obs_mode in ("image", "state"):
            print(json.dumps(step_time(task, obs_mode)), flush=True)
        for controller in ("expert", "independent_marginals"):
            print(json.dumps(success(task, args.episodes, controller)), flush=True)


if __name__ == "__main__":
    main()

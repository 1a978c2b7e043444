"""RC-car tasks: step cost, and how the demonstrator and samplers built from it do.

    OMP_NUM_THREADS=1 python benchmarks/bench_car_envs.py --episodes 200 --out car_bench.json

Samplers, per task:
  demonstrator  `expert.act()`: one style (speed, reaction, turning) kept for the episode.
  joint         `expert.sample(1)`: a fresh demonstrator draw each step, (left, right) together.
  independent   left from one draw of `expert.sample(2)`, right from the other: the demonstrator's own
                marginals in the current state, sampled independently (what a per-dimension head does).
  DriveStraight also runs both samplers "blind" (no correction from the true pose), since a policy
  that sees eight zero bits cannot correct: that is the pair a learned policy actually imitates.
  LineFollow also runs "bits-only joint": `joint` while the bar sees tape (there the demonstrator's draw
  depends on the bits and its style alone), and while it sees none a draw from what 10 demonstrations
  (the reproduction's count) did with the bar dark. The demonstrator steers back by the true pose,
  which a policy reading the bits cannot: this is a perfect model of p(action | bits), the most a
  Markov policy on this observation can learn.
The paper reports independent 60% vs joint 90% on DriveStraight; 90 s vs 70 s on LineFollow.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from typing import Callable

import gymnasium
import numpy as np

import stochact  # noqa: F401  (registers the tasks)
from stochact.experts import Expert, make_expert
from stochact.experts.car import DriveStraightExpert, DriveStraightStyle

Sampler = Callable[[Expert], np.ndarray]

SAMPLERS: dict[str, Sampler] = {
    "demonstrator": lambda expert: expert.act(),
    "joint": lambda expert: expert.sample(1)[0],
    "independent": lambda expert: (lambda d: np.array([d[0, 0], d[1, 1]], np.float32))(expert.sample(2)),
}


def bits_only_joint(env: gymnasium.Env, demos: int = 10, seed: int = 0) -> Sampler:
    """`joint` where the bar sees tape, else a draw from the demonstrations' dark-bar actions."""
    expert = make_expert(env, seed=seed)
    dark = []
    for episode in range(demos):
        env.reset(seed=1000 + episode)
        expert.reset()
        while True:
            action = expert.act()
            if not env.unwrapped.bits.any():
                dark.append(action)
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    if not dark:
        raise RuntimeError(f"no dark-bar step in {demos} demonstrations: nothing to draw from")
    pool, rng = np.stack(dark), np.random.default_rng(seed)
    return lambda expert: pool[rng.integers(len(pool))] if not expert.env.bits.any() else expert.sample(1)[0]


def step_time(env_id: str, steps: int = 5000) -> float:
    """Microseconds per `env.step` under uniformly random in-box actions (resetting as episodes end)."""
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(0.0, 1.0, (steps, 2)).astype(np.float32)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return (time.perf_counter() - start) / steps * 1e6


def evaluate(env: gymnasium.Env, expert: Expert, sampler: Sampler, episodes: int) -> dict[str, object]:
    """Success rate, completion time (s, successes only) and failure reasons over seeded episodes."""
    outcomes: Counter[str] = Counter()
    times, modes = [], Counter()
    for episode in range(episodes):
        env.reset(seed=episode)
        expert.reset()
        while True:
            _, _, terminated, truncated, info = env.step(sampler(expert))
            if terminated or truncated:
                break
        outcome = "success" if info["is_success"] else (info["failure"] or "timeout")
        outcomes[outcome] += 1
        modes[str(info["mode"])] += 1
        if info["is_success"]:
            times.append(env.unwrapped.elapsed)
    return {
        "success_rate": outcomes["success"] / episodes,
        "time_mean_s": float(np.mean(times)) if times else None,
        "time_max_s": float(np.max(times)) if times else None,
        "outcomes": dict(outcomes),
        "modes": dict(modes),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=200, help="episodes per (task, sampler)")
    parser.add_argument("--out", default=None, help="write the figures as JSON here")
    args = parser.parse_args()

    results: dict[str, dict[str, object]] = {}
    for env_id in ("stochact/DriveStraight-v0", "stochact/LineFollow-v0"):
        env = gymnasium.make(env_id)
        task: dict[str, object] = {"step_us": step_time(env_id)}
        experts = {"": make_expert(env, seed=0)}
        if env_id == "stochact/DriveStraight-v0":
            experts["blind "] = DriveStraightExpert(env, seed=0, style=DriveStraightStyle(heading_gain=0.0, lateral_gain=0.0))
        samplers = dict(SAMPLERS)
        if env_id == "stochact/LineFollow-v0":
            samplers["bits-only joint"] = bits_only_joint(env)
        for prefix, expert in experts.items():
            for name, sampler in samplers.items():
                if prefix and name == "demonstrator":
                    continue
                start = time.perf_counter()
                task[prefix + name] = evaluate(env, expert, sampler, args.episodes)
                task[prefix + name]["wall_s"] = time.perf_counter() - start
        results[env_id] = task
        print(f"\n{env_id}: env.step {task['step_us']:.0f} us")
        for name, figures in task.items():
            if name == "step_us":
                continue
            time_mean = figures["time_mean_s"]
            time_text = f"{time_mean:6.1f} s (max {figures['time_max_s']:.1f})" if time_mean is not None else "     -"
            print(f"  {name:20s} success {figures['success_rate']:6.1%}  time {time_text}  {figures['outcomes']}  modes {figures['modes']}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"episodes": args.episodes, "results": results}, f, indent=2)


if __name__ == "__main__":
    main()

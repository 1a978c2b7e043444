"""Gymnasium-Robotics Fetch tasks: demonstrator success and mode shares, against drawing each action
dimension independently from the demonstrator's own marginals.

One JSON line per figure. Needs the `robotics` extra (gymnasium-robotics 1.4, mujoco 3.3). Run from the
repository root:

    OMP_NUM_THREADS=1 python benchmarks/bench_fetch_experts.py [--episodes 100] [--tasks FetchPush-v4] [--push-split 0.09]
        [--pick-overshoot 0.5]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from collections import Counter

import gymnasium
import numpy as np

from bench_external import demonstrator_options
from stochact.experts import make_expert
from stochact.experts.base import independent_marginals
from stochact.experts.fetch import block_frame, read_state, way_past

DRAWS = 64
"""Joint draws per step from which the independent-marginal action is assembled."""
DISTURBED = 0.02
"""Block displacement (m) before the first push (or in the whole episode, with no push) that counts as
knocking the block on the way."""


def _first_key(action: np.ndarray) -> str | None:
    moved = np.flatnonzero(action[:3])
    return "xyz"[moved[0]] if len(moved) else None


def run(task: str, episodes: int, controller: str, push_split: float = 0.0, pick_overshoot: float = 0.0) -> dict:
    """Success, mode shares and mean steps to first success of `controller` over `episodes` seeds.

    Push's mode is the way the grip first got past the block (over it, or on its left or right) before
    its first push, "none" if it never did; for the demonstrator `route_kept` is the share of episodes
    whose way past is the route it drew."""
    env = gymnasium.make(f"gymnasium_robotics:{task}")
    expert = make_expert(env, seed=0, options=demonstrator_options(task, push_split, pick_overshoot))
    rng = np.random.default_rng(12345)
    wins, modes, steps, disturbed, kept = 0, Counter(), [], 0, 0
    for episode in range(episodes):
        env.reset(seed=episode)
        expert.reset()
        start = read_state(env.unwrapped).block[:2]
        mode, pushed, knocked, first_success = None, False, False, None
        along = -np.inf  # where the grip was a step ago; nothing to cross at the first step
        for t in range(env.spec.max_episode_steps):
            if task == "FetchPush-v4" and not pushed:
                s = read_state(env.unwrapped)
                previous, along = along, block_frame(s).along
                if mode is None and previous >= 0 > along:
                    mode = way_past(s)
                pushed = expert.phase() == "push"
                knocked = np.linalg.norm(s.block[:2] - start) > DISTURBED
            if controller == "expert":
                action = expert.act()
            elif controller == "joint_per_step":
                action = expert.sample(1)[0]
            else:
                action = independent_marginals(expert.sample(DRAWS), rng)
            if task == "FetchPickAndPlace-v4":
                mode = mode or _first_key(action)
            _, _, terminated, truncated, info = env.step(action)
            if info["is_success"] and first_success is None:
                first_success = t + 1
            if terminated or truncated:
                break
        wins += bool(info["is_success"])
        disturbed += task == "FetchPush-v4" and knocked
        modes["none" if mode is None else mode] += 1
        kept += task == "FetchPush-v4" and mode == expert.mode
        if first_success is not None:
            steps.append(first_success)
    env.close()
    figure = {
        "figure": "success_rate", "task": task, "controller": controller, "episodes": episodes,
        "success": wins / episodes,
        "mode_shares": {k: v / episodes for k, v in sorted(modes.items())},
        "mode_kind": "way past the block" if task == "FetchPush-v4" else "first key pressed",
        "mean_steps_to_success": round(float(np.mean(steps)), 1) if steps else None,
    }
    if task == "FetchPush-v4":
        figure["block_disturbed_before_push"] = disturbed / episodes
        if controller == "expert":
            figure["route_kept"] = kept / episodes
    return figure


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--tasks", nargs="+", default=["FetchPickAndPlace-v4", "FetchPush-v4"])
    parser.add_argument("--push-split", type=float, default=0.0, help="PushExpert.SPLIT_DISTANCE (m).")
    parser.add_argument("--pick-overshoot", type=float, default=0.0, help="PickAndPlaceExpert.OVERSHOOT.")
    args = parser.parse_args()
    for task in args.tasks:
        for controller in ("expert", "joint_per_step", "independent_marginals"):
            print(json.dumps(run(task, args.episodes, controller, args.push_split, args.pick_overshoot)), flush=True)


if __name__ == "__main__":
    main()

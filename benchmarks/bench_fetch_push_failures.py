"""Where trained policies fail on FetchPush: on the way to the block, or in the push itself.

    python benchmarks/bench_fetch_push_failures.py                      # 6 methods x 3 seeds x 50 episodes
    python benchmarks/bench_fetch_push_failures.py --methods autoregressive,independent --seeds 1

Needs the `robotics` extra. The cells are `bench_external.py`'s: the same 50 demonstrations, training budget, hidden
velocities, weights and held-out episode seeds. The sampling noise comes from another stream, so success counts
differ from its (by up to 17 of 150 measured). Each episode is classified by the demonstrator's own reading of the
state (`PushExpert.phase`): a failure is "knocked" if the block moved more than `bench_fetch_experts.DISTURBED` before the
grip first lined up to push it, "never_pushed" if the grip never lined up and the block stayed put, and
"after_clean_push" if the grip lined up with the block untouched and the push still missed the goal. Knocking the
block on the way is what mixing the routes does (`bench_fetch_experts.py`: the demonstrator's marginals drawn apart
disturb it in most episodes); a miss after a clean push is imprecision in the one phase every route shares.
Prints one JSON line per (method, seed), then one per method pooled over seeds.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from bench_external import DEMOS, EVAL_SEED, STEPS, WITHOUT_VELOCITIES
from bench_fetch_experts import DISTURBED

TASK = "gymnasium_robotics:FetchPush-v4"
METHODS = ("deterministic", "independent", "autoregressive", "variational", "diffusion", "flow")


def run_cell(dataset: str, method: str, seed: int, steps: int, episodes: int) -> dict:
    import gymnasium
    import numpy as np
    import torch

    torch.set_num_threads(1)
    import stochact
    from stochact.data.hdf5 import load_demonstrations
    from stochact.experts import make_expert
    from stochact.experts.fetch import read_state
    from stochact.evaluation.rollout import env_action

    demos, info = load_demonstrations(dataset)
    policy = stochact.make_policy(method, info.observation_space, info.action_space, seed=seed, demonstrations=demos, **WITHOUT_VELOCITIES)
    stochact.train(policy, demos, steps=steps, seed=seed, progress=False, episode_index=info.episode_index())
    env = gymnasium.make(TASK)
    reader = make_expert(env.unwrapped, seed=0)  # only its phase(): where the state stands
    generator = torch.Generator().manual_seed(seed)
    outcomes: Counter = Counter()
    for episode in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + 1000 * seed + episode)
        start = read_state(env.unwrapped).block[:2].copy()
        lined_up, knocked = False, False
        for _ in range(env.spec.max_episode_steps):
            lined_up = lined_up or reader.phase() == "push"
            if not lined_up:
                knocked = knocked or np.linalg.norm(read_state(env.unwrapped).block[:2] - start) > DISTURBED
            batch = {k: v[None] for k, v in obs.items()}
            action = np.asarray(policy.sample(batch, generator=generator)).reshape(-1)
            obs, _, terminated, truncated, info = env.step(env_action(action, env.action_space))
            if terminated or truncated:
                break
        if info["is_success"]:
            outcomes["success"] += 1
        else:
            outcomes["knocked" if knocked else "after_clean_push" if lined_up else "never_pushed"] += 1
    env.close()
    return {"task": TASK, "method": method, "seed": seed, "steps": steps, "episodes": episodes, **dict(sorted(outcomes.items()))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--steps", type=int, default=STEPS)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    from stochact.data.collect import collect

    methods = args.methods.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        dataset = Path(tmp) / "FetchPush-v4.hdf5"
        collect(TASK, DEMOS, seed=0, out=dataset, progress=False)
        with ProcessPoolExecutor(args.workers) as pool:
            futures = [pool.submit(run_cell, str(dataset), m, s, args.steps, args.episodes)
                       for m in methods for s in range(args.seeds)]
            cells = []
            for future in futures:
                cells.append(future.result())
                print(json.dumps(cells[-1]), flush=True)
    for method in methods:
        pooled: Counter = Counter()
        for cell in cells:
            if cell["method"] == method:
                pooled.update({k: v for k, v in cell.items() if k in ("success", "knocked", "never_pushed", "after_clean_push", "episodes")})
        print(json.dumps({"task": TASK, "method": method, "seeds": args.seeds, **dict(sorted(pooled.items()))}), flush=True)


if __name__ == "__main__":
    main()

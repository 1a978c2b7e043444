"""Joint fidelity of the iterative generative heads (diffusion, flow) on random ground-truth joints, by sampling steps.

    python benchmarks/bench_random_joints_generative.py [--seeds 0-9] [--steps 1,2,5,10,20] [--train-steps 3000]

Each method is trained once per problem and then sampled with each number of steps (the weights do not depend on
it). Prints one JSON line per (problem, method, steps): energy distance (continuous) or TV (categorical) and the
off-support rate, means over the probes and the worst probe; `method: "truth"` is a second draw from the ground
truth, the floor that the finite sample sizes leave.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

import stochact
from stochact.data.random_joints import random_categorical_joint, random_continuous_joint


class GroundTruth:
    """Samples the problem's own p(a|o) through the policy interface that `SyntheticProblem.measure` calls."""

    def __init__(self, problem, seed: int):
        self.draw, self.rng = problem.draw, np.random.default_rng(seed)

    def sample(self, observations, generator=None):
        return self.draw(observations, self.rng)


def seed_range(text: str) -> list[int]:
    first, _, last = text.partition("-")
    return list(range(int(first), int(last or first) + 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=seed_range, default=seed_range("0-9"), help="problem seeds, e.g. 0-9")
    parser.add_argument("--kinds", default="continuous2d,continuous3d,categorical")
    parser.add_argument("--methods", default="diffusion,flow")
    parser.add_argument("--steps", default="1,2,5,10,20", help="sampling steps to measure")
    parser.add_argument("--train-steps", type=int, default=3000)
    parser.add_argument("--samples-per-probe", type=int, default=500)
    args = parser.parse_args()
    torch.set_num_threads(1)
    builders = {
        "continuous2d": lambda seed: random_continuous_joint(seed, action_dim=2),
        "continuous3d": lambda seed: random_continuous_joint(seed, action_dim=3),
        "categorical": random_categorical_joint,
    }
    for kind in args.kinds.split(","):
        for seed in args.seeds:
            problem = builders[kind](seed)
            common = {"problem": problem.name, "kind": kind}
            truth = problem.measure(GroundTruth(problem, seed + 1), samples_per_probe=args.samples_per_probe)
            print(json.dumps({**common, "method": "truth", **truth}), flush=True)
            for method in args.methods.split(","):
                trained = stochact.make_policy(method, problem.observation_space, problem.action_space,
                                                demonstrations=problem.demonstrations)
                start = time.perf_counter()
                stochact.train(trained, problem.demonstrations, steps=args.train_steps, seed=0, progress=False)
                train_s = time.perf_counter() - start
                for steps in [int(s) for s in args.steps.split(",")]:
                    policy = stochact.make_policy(method, problem.observation_space, problem.action_space, sampling_steps=steps)
                    policy.load_state_dict(trained.state_dict())
                    result = problem.measure(policy, samples_per_probe=args.samples_per_probe)
                    rounded = {k: round(v, 4) for k, v in result.items()}
                    print(json.dumps({**common, "method": method, "sampling_steps": steps, **rounded, "train_s": round(train_s, 1)}), flush=True)


if __name__ == "__main__":
    main()

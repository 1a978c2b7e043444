"""How faithfully each head fits joints nobody picked: random categorical and continuous ground-truth problems.

    python benchmarks/bench_random_joints.py                  # 20 + 20 problems, the default methods
    python benchmarks/bench_random_joints.py --kind continuous --problems 5 --methods autoregressive
    python benchmarks/bench_random_joints.py --kind continuous --policy-kwargs '{"bin_offsets": true}'

Categorical: `random_categorical_joint` over MultiDiscrete([3, 3, 3, 2]), 3 one-hot observations with 1-4 modes each,
3000 samples, 3000 steps at batch 128; the figure is the worst observation's total variation (bar: <= 0.08) and the
off-support mass, beside what the product of the true marginals puts off the support. Continuous: half 2-D, half 3-D
`random_continuous_joint` problems; energy distance and off-support mass (tolerance 0.05) per probe, beside the floor
that a second sample of the truth gets with the same estimator. One JSON line per (problem, method), then a summary
line per method.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

CATEGORICAL_METHODS = ("independent", "autoregressive", "variational", "joint")
CONTINUOUS_METHODS = ("independent", "autoregressive", "variational", "deterministic")
TV_BAR = 0.08


class TruthSampler:
    """Draws from the ground truth behind `sample`, so the estimators' floor is measured like a policy."""

    def __init__(self, problem, seed: int = 1):
        self.problem, self.rng = problem, np.random.default_rng(seed)

    def sample(self, observations, generator=None):
        return self.problem.draw(observations, self.rng)


def make_problem(kind: str, index: int):
    from stochact.data.random_joints import random_categorical_joint, random_continuous_joint

    if kind == "categorical":
        return random_categorical_joint(seed=index)
    return random_continuous_joint(seed=index, action_dim=2 + index % 2)


def run(kind: str, index: int, method: str, steps: int, policy_kwargs: dict) -> dict:
    import torch

    torch.set_num_threads(1)
    import stochact
    from stochact.data.random_joints import independent_off_support

    problem = make_problem(kind, index)
    start = time.perf_counter()
    policy = stochact.make_policy(method, problem.observation_space, problem.action_space, seed=0, demonstrations=problem.demonstrations,
                                 **policy_kwargs)
    stochact.train(policy, problem.demonstrations, steps=steps, batch_size=128, seed=0, progress=False)
    record = {"problem": problem.name, "method": method, "train_s": round(time.perf_counter() - start, 1)}
    if policy_kwargs:
        record["policy_kwargs"] = policy_kwargs
    record |= {k: round(v, 4) for k, v in problem.measure(policy, samples_per_probe=2000).items()}
    if kind == "categorical":
        record["independent_truth_off_support_max"] = round(
            max(independent_off_support(problem.distribution(p)) for p in problem.probes), 4
        )
    else:
        floor = problem.measure(TruthSampler(problem), samples_per_probe=2000)
        record["floor_energy_distance_max"] = round(floor["energy_distance_max"], 4)
        record["floor_off_support_max"] = round(floor["off_support_max"], 4)
    return record


def summarise(records: list[dict], kind: str, method: str) -> dict:
    mine = [r for r in records if r["method"] == method]
    if kind == "categorical":
        return {
            "kind": kind, "method": method, "problems": len(mine),
            "share_tv_max_le_0.08": round(float(np.mean([r["tv_max"] <= TV_BAR for r in mine])), 3),
            "tv_max_median": round(float(np.median([r["tv_max"] for r in mine])), 4),
            "tv_max_worst": round(max(r["tv_max"] for r in mine), 4),
            "off_support_mean": round(float(np.mean([r["off_support"] for r in mine])), 4),
        }
    return {
        "kind": kind, "method": method, "problems": len(mine),
        "energy_distance_max_median": round(float(np.median([r["energy_distance_max"] for r in mine])), 4),
        "energy_distance_max_worst": round(max(r["energy_distance_max"] for r in mine), 4),
        "floor_energy_distance_max_worst": round(max(r["floor_energy_distance_max"] for r in mine), 4),
        "off_support_max_worst": round(max(r["off_support_max"] for r in mine), 4),
        "off_support_mean": round(float(np.mean([r["off_support"] for r in mine])), 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", choices=("categorical", "continuous", "both"), default="both")
    parser.add_argument("--problems", type=int, default=20)
    parser.add_argument("--first", type=int, default=0, help="Index of the first problem (to split a run).")
    parser.add_argument("--methods", default=None, help="Comma-separated; default depends on the kind.")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--policy-kwargs", type=json.loads, default={}, help="JSON overrides for make_policy.")
    args = parser.parse_args()
    kinds = ("categorical", "continuous") if args.kind == "both" else (args.kind,)
    for kind in kinds:
        methods = args.methods.split(",") if args.methods else (
            CATEGORICAL_METHODS if kind == "categorical" else CONTINUOUS_METHODS)
        jobs = [(kind, i, m, args.steps, args.policy_kwargs) for i in range(args.first, args.first + args.problems) for m in methods]
        records = []
        with ProcessPoolExecutor(args.workers) as pool:
            for future in as_completed([pool.submit(run, *job) for job in jobs]):
                records.append(future.result())
                print(json.dumps(records[-1]), flush=True)
        for method in methods:
            print(json.dumps(summarise(records, kind, method)), flush=True)


if __name__ == "__main__":
    main()

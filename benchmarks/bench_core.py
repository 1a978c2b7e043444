"""Inference latency, inference throughput and training throughput of every method, on one CPU thread.

    python benchmarks/bench_core.py [--repeats 200] [--device cpu]

Prints one JSON line per figure. Observations: a 16-dim vector, and the arm tasks' layout (150x150 RGB image,
end-effector position, gripper state); action: the arm's MultiDiscrete([3, 3, 3, 2]), and a 2-dim Box for the car.
Targets: autoregressive <= 1.3x independent at batch 1; image policy <= 5 ms at batch 1.
`sample_many64_ms` is 64 draws for one observation with `Policy.sample_many` (encoded once), beside `sample` on 64
copies of it.
`latency_by_sampling_steps_ms` is the iterative heads' (diffusion, flow) batch-1 latency at 1, 5, 10 and 20 network
evaluations, on the vector observation (target: <= 3 ms at 10 steps).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch
from gymnasium import spaces

import stochact

OBSERVATIONS = {
    "vector": spaces.Box(-1.0, 1.0, (16,), np.float32),
    "image150+state": spaces.Dict(
        {
            "image": spaces.Box(0, 255, (150, 150, 3), np.uint8),
            "ee_pos": spaces.Box(-1.0, 1.0, (3,), np.float32),
            "gripper": spaces.Box(0.0, 1.0, (1,), np.float32),
        }
    ),
}
SAMPLING_STEPS = (1, 5, 10, 20)
ITERATIVE_METHODS = ("diffusion", "flow")
ACTIONS = {"arm": spaces.MultiDiscrete([3, 3, 3, 2]), "car": spaces.Box(0.0, 1.0, (2,), np.float32)}


def batch_of(space: spaces.Space, n: int, rng: np.random.Generator):
    if isinstance(space, spaces.Dict):
        return {key: batch_of(sub, n, rng) for key, sub in space.spaces.items()}
    if isinstance(space, spaces.MultiDiscrete):
        return rng.integers(0, space.nvec, size=(n, len(space.nvec)))
    if space.dtype == np.uint8:
        return rng.integers(0, 256, size=(n, *space.shape), dtype=np.uint8)
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)


def median_seconds(fn, repeats: int) -> float:
    for _ in range(max(3, repeats // 10)):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def emit(**record) -> None:
    print(json.dumps(record), flush=True)


def sampling_steps_latency(repeats: int, device: torch.device, rng: np.random.Generator) -> None:
    """Batch-1 latency of the iterative heads against their number of sampling steps."""
    obs_space = OBSERVATIONS["vector"]
    one = batch_of(obs_space, 1, rng)
    for act_name, act_space in ACTIONS.items():
        for method in ITERATIVE_METHODS:
            for steps in SAMPLING_STEPS:
                policy = stochact.make_policy(method, obs_space, act_space, sampling_steps=steps).to(device)
                generator = torch.Generator(device).manual_seed(0)
                b1 = median_seconds(lambda: policy.sample(one, generator=generator), repeats)
                emit(
                    figure="latency_by_sampling_steps_ms", value=round(b1 * 1e3, 3), sampling_steps=steps,
                    observation="vector", action=act_name, method=method, device=str(device),
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--train-steps", type=int, default=30)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    device = torch.device(args.device)
    for obs_name, obs_space in OBSERVATIONS.items():
        for act_name, act_space in ACTIONS.items():
            latency_b1: dict[str, float] = {}
            for method in stochact.methods():
                if method == "joint" and act_name == "car":
                    continue
                policy = stochact.make_policy(method, obs_space, act_space).to(device)
                one, many = batch_of(obs_space, 1, rng), batch_of(obs_space, 256, rng)
                generator = torch.Generator(device).manual_seed(0)
                b1 = median_seconds(lambda: policy.sample(one, generator=generator), args.repeats)
                b256 = median_seconds(lambda: policy.sample(many, generator=generator), max(10, args.repeats // 20))
                # Evaluation's fidelity pass: 64 draws for one observation, encoded once vs as 64 copies.
                copies = {k: np.repeat(v, 64, axis=0) for k, v in one.items()} if isinstance(one, dict) else np.repeat(one, 64, axis=0)
                many = median_seconds(lambda: policy.sample_many(one, 64, generator=generator), max(10, args.repeats // 10))
                repeated = median_seconds(lambda: policy.sample(copies, generator=generator), max(10, args.repeats // 10))
                latency_b1[method] = b1
                common = {"observation": obs_name, "action": act_name, "method": method, "device": str(device)}
                emit(figure="latency_batch1_ms", value=round(b1 * 1e3, 3), **common)
                emit(figure="throughput_batch256_per_s", value=round(256 / b256, 1), **common)
                emit(figure="sample_many64_ms", value=round(many * 1e3, 3), sample_on_64_copies_ms=round(repeated * 1e3, 3), **common)

                demos = stochact.Demonstrations(batch_of(obs_space, 512, rng), batch_of(act_space, 512, rng))
                start = time.perf_counter()
                stochact.train(policy, demos, steps=args.train_steps, batch_size=64, progress=False)
                elapsed = time.perf_counter() - start
                emit(figure="train_samples_per_s", value=round(args.train_steps * 64 / elapsed, 1), **common)
            ratio = latency_b1["autoregressive"] / latency_b1["independent"]
            emit(figure="autoregressive_over_independent_batch1", value=round(ratio, 3), observation=obs_name, action=act_name, target="<= 1.3")
    sampling_steps_latency(args.repeats, device, rng)


if __name__ == "__main__":
    main()

"""Inference latency, inference throughput and training throughput of every method, on one CPU thread.

    python benchmarks/bench_core.py [--rounds 10] [--repeats 50] [--device cpu]
    python benchmarks/bench_core.py --methods independent autoregressive --rounds 20   # the batch-1 ratio alone

Prints one JSON line per figure. Observations: a 16-dim vector, and the arm tasks' layout (150x150 RGB image,
end-effector position, gripper state); action: the arm's MultiDiscrete([3, 3, 3, 2]), and a 2-dim Box for the car.
Targets: autoregressive <= 1.3x independent at batch 1; image policy <= 5 ms at batch 1.
`sample_many64_ms` is 64 draws for one observation with `Policy.sample_many` (encoded once), beside `sample` on 64
copies of it.
`latency_by_sampling_steps_ms` is the iterative heads' (diffusion, flow) batch-1 latency at 1, 5, 10 and 20 network
evaluations, on the vector observation (target: <= 3 ms at 10 steps).
`latency_batch1_by_memory_ms` and `train_samples_per_s_by_memory` are the cost of memory, for one method (the
first of `--methods`, autoregressive by default) on each observation: observation history H = 1, 2, 4
(`n_obs_steps`), the recurrent encoder (`recurrent="gru"`, seq_length 4 and 10) and the previous action
(`previous_actions=1`). Latency is one actor step (`policy.actor(1).act`), what a rollout pays per step: history
re-encodes its H frames, the GRU encodes the new frame once and steps its T carried states. Training reads windows of 32-step episodes.

The methods are timed interleaved, as `bench_distributed.py` alternates its runs: each round times every method once,
for a block of calls, in a freshly shuffled order, and takes the block's median call; each figure is the median over
rounds, with the smallest and largest round beside it (`min`, `max`). A 2-core machine shared with other jobs swings
one pass over the methods by a factor of two, and a load that comes and goes then favours whichever method ran while
it was away; round by round every method meets the same load. `autoregressive_over_independent_batch1` is the ratio
of the two methods' latencies within each round (timed moments apart), then its median over rounds. Training
throughput is interleaved the same way, one training run per method per round.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable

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


def interleaved(
    calls: dict[str, Callable[[], object]], rounds: int, block: int, rng: np.random.Generator, warm_up: bool = True,
) -> dict[str, list[float]]:
    """Seconds per call of every entry in every round: each round runs each entry `block` times, the entries in a
    fresh random order, and keeps the median of those calls' times, which a call the scheduler interrupted does not
    move. With `warm_up` each entry is first called once untimed (lazy set-up, caches)."""
    for fn in calls.values() if warm_up else ():
        fn()
    names = list(calls)
    seconds: dict[str, list[float]] = {name: [] for name in names}
    for _ in range(rounds):
        for index in rng.permutation(len(names)):
            fn, times = calls[names[index]], []
            for _ in range(block):
                start = time.perf_counter()
                fn()
                times.append(time.perf_counter() - start)
            seconds[names[index]].append(statistics.median(times))
    return seconds


def over_rounds(per_round: list[float], digits: int = 3) -> dict[str, float | int]:
    """A figure's median over rounds (`value`) with the smallest and largest round."""
    return {
        "value": round(statistics.median(per_round), digits),
        "min": round(min(per_round), digits),
        "max": round(max(per_round), digits),
        "rounds": len(per_round),
    }


def emit(**record) -> None:
    print(json.dumps(record), flush=True)


def sampling_steps_latency(args: argparse.Namespace, device: torch.device, rng: np.random.Generator) -> None:
    """Batch-1 latency of the iterative heads against their number of sampling steps, all settings interleaved."""
    obs_space = OBSERVATIONS["vector"]
    one = batch_of(obs_space, 1, rng)
    generator = torch.Generator(device).manual_seed(0)
    settings = [(a, m, s) for a in ACTIONS for m in ITERATIVE_METHODS if m in args.methods for s in SAMPLING_STEPS]
    calls = {}
    for act_name, method, steps in settings:
        policy = stochact.make_policy(method, obs_space, ACTIONS[act_name], sampling_steps=steps).to(device)
        calls[f"{act_name}/{method}/{steps}"] = lambda policy=policy: policy.sample(one, generator=generator)
    seconds = interleaved(calls, args.rounds, args.repeats, rng)
    for (act_name, method, steps), key in zip(settings, calls):
        emit(
            figure="latency_by_sampling_steps_ms", **over_rounds([s * 1e3 for s in seconds[key]]), sampling_steps=steps,
            observation="vector", action=act_name, method=method, device=str(device),
        )


MEMORY = {"H1": {}, "H2": {"n_obs_steps": 2}, "H4": {"n_obs_steps": 4},
          "gru4": {"recurrent": "gru", "seq_length": 4}, "gru10": {"recurrent": "gru", "seq_length": 10},
          "previous1": {"previous_actions": 1}}
"""The memory options `memory_cost` times, by label."""
MEMORY_METHOD = "autoregressive"


def memory_cost(args: argparse.Namespace, device: torch.device, rng: np.random.Generator) -> None:
    """Batch-1 actor-step latency and training throughput of each `MEMORY` option, all interleaved per figure."""
    method = MEMORY_METHOD if MEMORY_METHOD in args.methods else args.methods[0]
    act_space = ACTIONS["arm"]
    for obs_name, obs_space in OBSERVATIONS.items():
        one = batch_of(obs_space, 1, rng)
        policies = {label: stochact.make_policy(method, obs_space, act_space, **options).to(device) for label, options in MEMORY.items()}
        generator = torch.Generator(device).manual_seed(0)
        actors = {label: policy.actor(1) for label, policy in policies.items()}
        seconds = interleaved({label: lambda a=a: a.act(one, generator=generator) for label, a in actors.items()},
                              args.rounds, args.repeats, rng)
        demos = stochact.Demonstrations(batch_of(obs_space, 512, rng), batch_of(act_space, 512, rng))
        episodes = np.repeat(np.arange(16), 32)
        train_calls = {
            label: lambda p=p: stochact.train(p, demos, steps=args.train_steps, batch_size=64, progress=False, episode_index=episodes)
            for label, p in policies.items()
        }
        train_seconds = interleaved(train_calls, args.train_rounds, 1, rng, warm_up=False)
        for label, options in MEMORY.items():
            common = {"observation": obs_name, "action": "arm", "method": method, "memory": label, **options, "device": str(device)}
            emit(figure="latency_batch1_by_memory_ms", **over_rounds([t * 1e3 for t in seconds[label]]), **common)
            emit(figure="train_samples_per_s_by_memory", **over_rounds([args.train_steps * 64 / t for t in train_seconds[label]], 1), **common)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10, help="Rounds of interleaved timing; figures are their medians.")
    parser.add_argument("--repeats", type=int, default=50,
                        help="Batch-1 calls per method per round (batch 256 and the 64-draw figures make fewer).")
    parser.add_argument("--train-steps", type=int, default=30, help="Training steps per method per training round.")
    parser.add_argument("--train-rounds", type=int, default=3, help="Rounds of interleaved training.")
    parser.add_argument("--methods", nargs="+", default=list(stochact.methods()), choices=stochact.methods())
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--memory-only", action="store_true", help="Time only the memory options (`memory_cost`).")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    device = torch.device(args.device)
    if args.memory_only:
        memory_cost(args, device, rng)
        return
    for obs_name, obs_space in OBSERVATIONS.items():
        one, many = batch_of(obs_space, 1, rng), batch_of(obs_space, 256, rng)
        # Evaluation's fidelity pass: 64 draws for one observation, encoded once vs as 64 copies.
        copies = {k: np.repeat(v, 64, axis=0) for k, v in one.items()} if isinstance(one, dict) else np.repeat(one, 64, axis=0)
        for act_name, act_space in ACTIONS.items():
            methods = [m for m in args.methods if not (m == "joint" and act_name == "car")]
            policies = {m: stochact.make_policy(m, obs_space, act_space).to(device) for m in methods}
            generator = torch.Generator(device).manual_seed(0)
            fewer = max(1, args.repeats // 25)
            timed = {  # figure: (the call for a policy, calls per round)
                "latency_batch1": (lambda p: lambda: p.sample(one, generator=generator), args.repeats),
                "batch256": (lambda p: lambda: p.sample(many, generator=generator), max(1, args.repeats // 50)),
                "sample_many64": (lambda p: lambda: p.sample_many(one, 64, generator=generator), fewer),
                "sample_on_64_copies": (lambda p: lambda: p.sample(copies, generator=generator), fewer),
            }
            seconds = {
                name: interleaved({m: call(p) for m, p in policies.items()}, args.rounds, block, rng)
                for name, (call, block) in timed.items()
            }
            demos = stochact.Demonstrations(batch_of(obs_space, 512, rng), batch_of(act_space, 512, rng))
            train_calls = {
                m: lambda p=p: stochact.train(p, demos, steps=args.train_steps, batch_size=64, progress=False)
                for m, p in policies.items()
            }
            train_seconds = interleaved(train_calls, args.train_rounds, 1, rng, warm_up=False)  # a call is a whole run
            for method in methods:
                common = {"observation": obs_name, "action": act_name, "method": method, "device": str(device)}
                ms = {name: [s * 1e3 for s in by_method[method]] for name, by_method in seconds.items()}
                emit(figure="latency_batch1_ms", **over_rounds(ms["latency_batch1"]), **common)
                emit(figure="throughput_batch256_per_s", **over_rounds([256e3 / t for t in ms["batch256"]], 1), **common)
                copies_ms = over_rounds(ms["sample_on_64_copies"])["value"]
                emit(figure="sample_many64_ms", **over_rounds(ms["sample_many64"]), sample_on_64_copies_ms=copies_ms, **common)
                rates = [args.train_steps * 64 / s for s in train_seconds[method]]
                emit(figure="train_samples_per_s", **over_rounds(rates, 1), **common)
            if {"autoregressive", "independent"} <= set(methods):
                b1 = seconds["latency_batch1"]
                ratios = [a / i for a, i in zip(b1["autoregressive"], b1["independent"])]
                emit(
                    figure="autoregressive_over_independent_batch1", **over_rounds(ratios), observation=obs_name,
                    action=act_name, target="<= 1.3", cpus=os.cpu_count(),
                    load_average_1min=round(os.getloadavg()[0], 2), torch=torch.__version__,
                )
    sampling_steps_latency(args, device, rng)
    memory_cost(args, device, rng)


if __name__ == "__main__":
    main()

"""Where the autoregressive head's batch-1 sampling time goes, against the independent head's, on one CPU thread.

    python benchmarks/bench_autoregressive_latency.py [--rounds 15] [--calls 200]

The arm's actions (MultiDiscrete [3, 3, 3, 2]) and a 16-dim vector observation, the default networks. Prints one
JSON line per figure, each the median over interleaved rounds (each round times every call once, a block of
`--calls`, in a fresh order) with the smallest and largest round:

- `policy_sample_us`: the whole `Policy.sample` of each head, the figure `bench_core.py` takes its ratio of;
- `head_sample_us`: the head's `sample` alone, on features computed once;
- `matrix_vector_us`: the matrix-vector products each head's sampling cannot avoid at batch 1, timed alone with
  the head's own weight shapes (the autoregressive head runs one hidden layer per dimension, 4 here, where the
  independent head runs one for all), which bounds the ratio from below whatever the rest costs;
- `compiled_loop_us`: the autoregressive sampling loop compiled by `torch.compile` (inductor, weights frozen), beside
  the same loop run eagerly, to see whether compiling it pays at batch 1 (only with `--compile`, which takes a
  C++ compiler and about 10 s per loop).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from gymnasium import spaces

import stochact

OBSERVATION = spaces.Box(-1.0, 1.0, (16,), np.float32)
ACTION = spaces.MultiDiscrete([3, 3, 3, 2])


def interleaved(calls: dict[str, Callable[[], object]], rounds: int, block: int) -> dict[str, list[float]]:
    """Microseconds per call of every entry in every round, entries in a fresh order each round."""
    rng = np.random.default_rng(0)
    for call in calls.values():
        call()
    times: dict[str, list[float]] = {name: [] for name in calls}
    names = list(calls)
    for _ in range(rounds):
        for index in rng.permutation(len(names)):
            call = calls[names[index]]
            start = time.perf_counter()
            for _ in range(block):
                call()
            times[names[index]].append((time.perf_counter() - start) / block * 1e6)
    return times


def emit(figure: str, values: list[float], digits: int = 1, **labels: object) -> None:
    print(json.dumps({"figure": figure, "value": round(statistics.median(values), digits), "min": round(min(values), digits),
                      "max": round(max(values), digits), "rounds": len(values), **labels}), flush=True)


def matrix_vector_calls(head: torch.nn.Module, method: str, features: torch.Tensor) -> Callable[[], object]:
    """The head's unavoidable batch-1 matrix-vector products, with its own weights."""
    if method == "autoregressive":
        first, hidden = head.first_weight[: features.shape[1]].detach(), [w.detach() for w in head.weights]
        bias = head.first_bias.detach()
        inputs = [torch.zeros(1, w.shape[1]) for w in hidden]

        def products():
            torch.addmm(bias, features, first)
            for weights, x in zip(hidden, inputs):
                for k in range(len(weights)):
                    torch.mm(x, weights[k])
        return products
    layers = [m for m in head.distribution.net if isinstance(m, torch.nn.Linear)]
    inputs = [torch.zeros(1, layer.in_features) for layer in layers]
    return lambda: [torch.nn.functional.linear(x, layer.weight, layer.bias) for x, layer in zip(inputs, layers)]


def compiled_loop(head: torch.nn.Module, features: torch.Tensor) -> tuple[Callable[[], object], Callable[[], object]]:
    """The autoregressive head's categorical sampling loop (noise given), eager and compiled with frozen weights."""
    import torch._inductor.config as inductor

    inductor.freezing = True
    sizes = [d.size for d in head.dims]
    hidden = head.hidden

    class Loop(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.head = head

        def forward(self, features, *gumbels):
            h_ = self.head
            pre = torch.addmm(h_.first_bias, features, h_.first_weight[: features.shape[1]])
            values = []
            for k, size in enumerate(sizes):
                h = pre[:, k * hidden : (k + 1) * hidden].relu()
                for weights, biases in zip(h_.weights[:-1], h_.biases[:-1]):
                    h = torch.addmm(biases[k], h, weights[k]).relu()
                h = torch.addmm(h_.biases[-1][k], h, h_.weights[-1][k])[:, :size]
                value = (h + gumbels[k]).argmax(-1)
                values.append(value)
                if k < len(sizes) - 1:
                    start = h_.offsets[k]
                    pre = pre + h_.first_weight[start : start + size].index_select(0, value)
            return torch.stack(values, 1)

    loop = Loop().eval()
    gumbels = [torch.rand(1, size) for size in sizes]
    compiled = torch.compile(loop)
    with torch.no_grad():
        compiled(features, *gumbels)
    return (lambda: loop(features, *gumbels)), (lambda: compiled(features, *gumbels))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--calls", type=int, default=200, help="Calls per entry per round.")
    parser.add_argument("--compile", action="store_true", help="Also time the loop compiled by torch.compile.")
    args = parser.parse_args()
    torch.set_num_threads(1)
    observation = np.random.default_rng(0).uniform(-1, 1, (1, 16)).astype(np.float32)
    generator = torch.Generator().manual_seed(0)
    policies = {m: stochact.make_policy(m, OBSERVATION, ACTION) for m in ("independent", "autoregressive")}
    with torch.inference_mode():
        features = policies["independent"].encoder(policies["independent"].observation_tensors(observation))
    calls: dict[str, Callable[[], object]] = {}
    for method, policy in policies.items():
        calls[f"policy_sample_us/{method}"] = lambda p=policy: p.sample(observation, generator=generator)
        calls[f"head_sample_us/{method}"] = lambda p=policy: p.head.sample(features, generator)
        calls[f"matrix_vector_us/{method}"] = matrix_vector_calls(policy.head, method, features)
    with torch.inference_mode():
        times = interleaved(calls, args.rounds, args.calls)
    for name, values in times.items():
        figure, method = name.split("/")
        emit(figure, values, method=method, torch=torch.__version__)
    for figure in ("policy_sample_us", "matrix_vector_us"):
        ratios = [a / i for a, i in zip(times[f"{figure}/autoregressive"], times[f"{figure}/independent"])]
        emit(f"{figure}_autoregressive_over_independent", ratios, digits=3)
    extra = times["matrix_vector_us/autoregressive"], times["matrix_vector_us/independent"]
    independent = times["policy_sample_us/independent"]
    floors = [(i + a - b) / i for i, a, b in zip(independent, *extra)]  # the independent policy plus the extra products
    emit("ratio_floor_from_matrix_vector_products", floors, digits=3)
    if args.compile:
        eager, compiled = compiled_loop(policies["autoregressive"].head, features)
        with torch.no_grad():
            loop_times = interleaved({"eager": eager, "compiled": compiled}, args.rounds, args.calls)
        for variant, values in loop_times.items():
            emit("compiled_loop_us", values, variant=variant)


if __name__ == "__main__":
    main()

"""Training throughput of one process vs two torchrun processes (gloo on CPU) on a vector task, as JSON lines.

    PYTHONPATH=src python benchmarks/bench_distributed.py                          # global batches 256, 2048, 8192
    PYTHONPATH=src python benchmarks/bench_distributed.py --batch-size 256 --repeats 1   # a quick look

Both runs go through `python -m stochact train` with the same global batch, so they also give the weight
difference the all-reduce leaves (float rounding only, grown over the steps). samples/s is `stochact.train`'s own
figure at the last step: the loop only, without start-up. Each process gets `--threads` torch threads. One and two
processes alternate `--repeats` times and the speedup is the ratio of the medians, because a 2-core machine shared
with anything else swings a single pair of runs by a factor of two.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

import stochact
from stochact.data.hdf5 import DemoWriter
from stochact.data.synthetic import matched_motors

SRC = Path(__file__).resolve().parents[1] / "src"


def write_dataset(path: Path, samples: int) -> None:
    problem = matched_motors(samples)
    with DemoWriter(path, "bench/vector", observation_space=problem.observation_space, action_space=problem.action_space) as writer:
        demos = problem.demonstrations
        writer.add_episode(list(demos.observations), demos.actions, np.zeros(len(demos)), seed=None, mode=None, success=True)


def run(processes: int, batch_size: int, data: Path, out: Path, args: argparse.Namespace) -> dict:
    train = ["-m", "stochact", "train", str(data), "--policy.method", args.method, "--training.steps", str(args.steps),
             "--training.batch_size", str(batch_size), "--training.val_fraction", "0", "--out", str(out), "--no-progress"]
    launcher = [sys.executable] if processes == 1 else [
        sys.executable, "--policy.method", "torch.distributed.run", "--standalone", f"--nproc_per_node={processes}"]
    env = {**os.environ, "PYTHONPATH": str(SRC), "OMP_NUM_THREADS": str(args.threads)}
    subprocess.run([*launcher, *train], env=env, check=True, capture_output=True, text=True)
    last = json.loads((out / "metrics.jsonl").read_text().splitlines()[-1])
    return {"processes": processes, "samples_per_s": round(last["samples_per_s"], 1), "loss": round(last["loss"], 4)}


def compare(batch_size: int, data: Path, root: Path, args: argparse.Namespace) -> None:
    rates: dict[int, list[float]] = {1: [], 2: []}
    for repeat in range(args.repeats):
        for processes in (1, 2):
            result = run(processes, batch_size, data, root / f"run{processes}", args)
            rates[processes].append(result["samples_per_s"])
            print(json.dumps({"method": args.method, "batch_size": batch_size, "threads": args.threads, "repeat": repeat,
                              **result}), flush=True)
    one, two = (stochact.load_policy(root / f"run{n}").state_dict() for n in (1, 2))
    difference = max(float((one[k].double() - two[k].double()).abs().max()) for k in one if one[k].numel())
    median = {n: float(np.median(values)) for n, values in rates.items()}
    print(json.dumps({
        "batch_size": batch_size,
        "median_samples_per_s": median,
        "speedup": round(median[2] / median[1], 2),
        "max_weight_difference": difference,
        "cpus": os.cpu_count(),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "torch": torch.__version__,
    }), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy.method", default="independent")
    parser.add_argument("--samples", type=int, default=20_000)
    parser.add_argument("--training.steps", type=int, default=100)
    parser.add_argument("--training.batch_size", type=int, nargs="+", default=[256, 2048, 8192],
                        help="Global batches to compare at: each is split between the processes.")
    parser.add_argument("--repeats", type=int, default=3, help="Pairs of runs per batch size.")
    parser.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of each process.")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        write_dataset(root / "vector.hdf5", args.samples)
        for batch_size in args.batch_size:
            compare(batch_size, root / "vector.hdf5", root, args)


if __name__ == "__main__":
    main()

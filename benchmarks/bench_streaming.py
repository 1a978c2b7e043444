"""Training throughput on an image dataset larger than the memory budget: in memory (a subset that fits) vs
streamed from the HDF5 file by DataLoader workers, as JSON lines.

    PYTHONPATH=src OMP_NUM_THREADS=1 python benchmarks/bench_streaming.py              # ~10.8 GB decoded, deleted after
    PYTHONPATH=src python benchmarks/bench_streaming.py --frames 4000 --steps 5          # a quick look

The dataset is written with the project's `DemoWriter` (per-frame gzip chunks, as `stochact collect` writes
images): 150x150x3 uint8 frames of blocky scenes with a moving square, plus a 4-number state. Lines:
`{"write": ...}` (dataset size, write time), `{"read": ...}` (loader alone, no model) and `{"train": ...}` (the
`stochact.train` loop, samples/s over the steps after the first), then `{"ratio": ...}` streaming / in memory.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import h5py
import numpy as np
import torch
from gymnasium import spaces

import stochact
from stochact.data.batches import GlobalBatches
from stochact.data.hdf5 import DemoWriter, load_demonstrations
from stochact.data.streaming import (
    StreamingConfig,
    dataset_nbytes,
    default_memory_budget,
    load_streaming,
    streamed_batches,
)

SIDE = 150
OBSERVATIONS = spaces.Dict({"image": spaces.Box(0, 255, (SIDE, SIDE, 3), np.uint8), "state": spaces.Box(-1.0, 1.0, (4,), np.float32)})
ACTIONS = spaces.Box(-1.0, 1.0, (2,), np.float32)
SUBSET_KEY = "in_memory_subset"


def episode(rng: np.random.Generator, length: int) -> tuple[list[dict], np.ndarray]:
    """A 15x15 random colour grid upscaled to 150x150 with per-pixel noise, a 20-pixel square moving across it; the state is the square's position and velocity, the action its next velocity."""
    background = np.repeat(np.repeat(rng.integers(0, 254, (15, 15, 3), dtype=np.uint8), 10, 0), 10, 1)
    position, velocity = rng.uniform(0, SIDE - 20, 2), rng.uniform(-3, 3, 2)
    observations, actions = [], []
    for _ in range(length):
        frame = background + rng.integers(0, 2, background.shape, dtype=np.uint8)  # sensor noise: gzip gets ~2.7x
        x, y = position.astype(int)
        frame[y : y + 20, x : x + 20] = 255
        state = np.concatenate([position / SIDE * 2 - 1, velocity / 3]).astype(np.float32)
        velocity = np.clip(velocity + rng.normal(0, 0.5, 2), -3, 3)
        position = np.clip(position + velocity, 0, SIDE - 20)
        observations.append({"image": frame, "state": state})
        actions.append(velocity / 3)
    return observations, np.asarray(actions, dtype=np.float32)


def write_dataset(path: Path, frames: int, episode_length: int, subset_frames: int) -> dict:
    start = time.perf_counter()
    rng = np.random.default_rng(0)
    episodes = -(-frames // episode_length)
    with DemoWriter(path, "bench/streaming", observation_space=OBSERVATIONS, action_space=ACTIONS) as writer:
        for _ in range(episodes):
            observations, actions = episode(rng, episode_length)
            writer.add_episode(observations, actions, np.zeros(episode_length), seed=None, mode=None, success=True)
    with h5py.File(path, "a") as file:  # robomimic's filter key: the first demos, small enough to load whole
        names = [f"demo_{i}" for i in range(max(1, subset_frames // episode_length))]
        file.create_dataset(f"mask/{SUBSET_KEY}", data=np.array(names, dtype="S"))
    return {
        "write": {
            "frames": episodes * episode_length,
            "decoded_gb": round(dataset_nbytes(path) / 1e9, 2),
            "file_gb": round(path.stat().st_size / 1e9, 2),
            "seconds": round(time.perf_counter() - start, 1),
        }
    }


def read_rate(demos, policy, steps: int, batch_size: int, config: StreamingConfig) -> float:
    """Samples/s of the loader alone (the training process only receives the batches)."""
    sampler = GlobalBatches(len(demos), batch_size, steps + 1, torch.Generator().manual_seed(1), window=config.window)
    batches = streamed_batches(demos, policy.obs_spec, policy.action_spec, sampler, config, torch.device("cpu"))
    next(batches)  # workers started, first batch read
    start = time.perf_counter()
    for _ in batches:
        pass
    return steps * batch_size / (time.perf_counter() - start)


def train_rate(demos, info, steps: int, batch_size: int, config: StreamingConfig) -> float:
    """Samples/s of `stochact.train` from the second step on (the first includes starting the workers)."""
    policy = stochact.make_policy("independent", info.observation_space, info.action_space, demonstrations=demos)
    history = stochact.train(policy, demos, steps=steps + 1, batch_size=batch_size, log_every=1, progress=False, streaming=config)
    first, last = history[0], history[-1]
    elapsed = (last["step"] + 1) * batch_size / last["samples_per_s"] - batch_size / first["samples_per_s"]
    return steps * batch_size / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--path", type=Path, default=Path("/tmp/stochact-bench-streaming.hdf5"))
    parser.add_argument("--frames", type=int, default=160_000, help="150x150x3 frames (67.5 KB each decoded).")
    parser.add_argument("--episode-length", type=int, default=200)
    parser.add_argument("--subset-frames", type=int, default=16_000, help="Frames of the in-memory comparison.")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--windows", type=int, nargs="+", default=[1, 8], help="Streaming draws of consecutive samples.")
    parser.add_argument("--keep", action="store_true", help="Keep the dataset file (reused by the next run).")
    args = parser.parse_args()

    if not args.path.exists():
        print(json.dumps(write_dataset(args.path, args.frames, args.episode_length, args.subset_frames)), flush=True)
    try:
        streamed, info = load_streaming(args.path)
        print(json.dumps({"dataset": {"samples": len(streamed), "decoded_gb": round(dataset_nbytes(args.path) / 1e9, 2),
                                      "default_budget_gb": round(default_memory_budget() / 1e9, 2)}}), flush=True)
        probe = stochact.make_policy("independent", info.observation_space, info.action_space)
        for window in args.windows:
            config = StreamingConfig(num_workers=args.workers, window=window)
            rate = read_rate(streamed, probe, args.steps, args.batch_size, config)
            print(json.dumps({"read": {"mode": "streaming", "workers": args.workers, "window": window,
                                       "samples_per_s": round(rate, 1)}}), flush=True)
        rates = {}
        for window in args.windows:
            config = StreamingConfig(num_workers=args.workers, window=window)
            rates[window] = train_rate(streamed, info, args.steps, args.batch_size, config)
            print(json.dumps({"train": {"mode": "streaming", "samples": len(streamed), "workers": args.workers,
                                        "window": window, "samples_per_s": round(rates[window], 2)}}), flush=True)
        subset, subset_info = load_demonstrations(args.path, filter_key=SUBSET_KEY)
        in_memory = train_rate(subset, subset_info, args.steps, args.batch_size, StreamingConfig())
        print(json.dumps({"train": {"mode": "in_memory", "samples": len(subset), "samples_per_s": round(in_memory, 2)}}), flush=True)
        print(json.dumps({"ratio": {f"window_{w}": round(rate / in_memory, 3) for w, rate in rates.items()},
                          "threads": torch.get_num_threads(), "cpus": os.cpu_count()}), flush=True)
    finally:
        if not args.keep:
            args.path.unlink(missing_ok=True)


if __name__ == "__main__":
    main()

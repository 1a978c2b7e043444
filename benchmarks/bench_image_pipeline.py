"""Training throughput and batch-1 latency of an image + state policy on one CPU thread, lever by lever.

    python benchmarks/bench_image_pipeline.py [--rounds 5] [--steps 8] [--random-shift 4] [--image-size 150]

The arm tasks' layout (a 150x150 RGB uint8 `image` by default, `ee_pos`, `gripper`), MultiDiscrete([3, 3, 3, 2])
actions, the autoregressive head, batch 64, 4 pixels of random shift by default (0: none, as in bench_core.py).
Each variant adds one lever to the one before:

- `baseline`: the "stride2" CNN fed as before: pixels made float first, then padded and cropped one image at a
  time, which leaves the batch contiguous for the convs;
- `batch_shift`: the whole uint8 batch shifted at once before the float conversion (`encoders.random_shift`),
  convs still contiguous;
- `channels_last`: convs and input in channels_last, the layout the (B, H, W, C) images already have (the shipped
  pipeline);
- `compact`: the "compact" CNN (the shipped default).

The machine may be shared, so the variants are interleaved round by round and the medians printed, one JSON line
per variant and figure; a last line gives each variant's speed-up over `baseline`. Target: `compact` >= 4x the
baseline's training samples/s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import types

import numpy as np
import torch
from gymnasium import spaces
from torch.nn import functional as F

import stochact
from stochact.model.encoders import ImageEncoder, random_shift
from bench_core import batch_of  # run from the repository root: python benchmarks/bench_image_pipeline.py



def arm_observation(image_size: int) -> spaces.Dict:
    return spaces.Dict(
        {
            "image": spaces.Box(0, 255, (image_size, image_size, 3), np.uint8),
            "ee_pos": spaces.Box(-1.0, 1.0, (3,), np.float32),
            "gripper": spaces.Box(0.0, 1.0, (1,), np.float32),
        }
    )


ACTION = spaces.MultiDiscrete([3, 3, 3, 2])
BATCH = 64


def per_image_shift_forward(self: ImageEncoder, images: torch.Tensor, augment: bool = False) -> torch.Tensor:
    """The former pipeline: scale to float, then replicate-pad and crop each image in a Python loop (whose stack
    leaves the batch contiguous; unshifted images keep the channels_last strides of the permuted input)."""
    x = images.permute(0, 3, 1, 2).float() / 255.0 - 0.5
    if augment and self.shift > 0:
        _, _, height, width = x.shape
        padded = F.pad(x, (self.shift,) * 4, mode="replicate")
        offsets = torch.randint(0, 2 * self.shift + 1, (len(x), 2)).tolist()
        x = torch.stack([padded[i, :, y : y + height, w : w + width] for i, (y, w) in enumerate(offsets)])
    return F.relu(self.project(self.conv(x).flatten(1)))


def batch_shift_contiguous_forward(self: ImageEncoder, images: torch.Tensor, augment: bool = False) -> torch.Tensor:
    """The shipped pipeline but with the convs in the contiguous (B, C, H, W) layout."""
    if augment and self.shift > 0:
        images = random_shift(images, self.shift)
    x = images.permute(0, 3, 1, 2).float().mul_(1 / 255.0).sub_(0.5).contiguous()
    return F.relu(self.project(self.conv(x).flatten(1)))


VARIANTS = {
    "baseline": ("stride2", per_image_shift_forward),
    "batch_shift": ("stride2", batch_shift_contiguous_forward),
    "channels_last": ("stride2", None),
    "compact": ("compact", None),
}


def build(cnn: str, forward, observation: spaces.Dict, shift: int) -> stochact.Policy:
    policy = stochact.make_policy("autoregressive", observation, ACTION, cnn=cnn, random_shift=shift)
    if forward is not None:
        encoder = policy.encoder.images["image"]
        encoder.conv.to(memory_format=torch.contiguous_format)
        encoder.forward = types.MethodType(forward, encoder)
    return policy


def batch1_latency_s(policy: stochact.Policy, one, repeats: int) -> float:
    generator = torch.Generator().manual_seed(0)
    for _ in range(3):
        policy.sample(one, generator=generator)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        policy.sample(one, generator=generator)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds; medians are over these")
    parser.add_argument("--steps", type=int, default=8, help="training steps per variant and round")
    parser.add_argument("--latency-repeats", type=int, default=30)
    parser.add_argument("--random-shift", type=int, default=4, help="pixels of random-shift augmentation")
    parser.add_argument("--image-size", type=int, default=150, help="side of the square image (reproduce.py uses 64)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    observation = arm_observation(args.image_size)
    demos = stochact.Demonstrations(batch_of(observation, 512, rng), batch_of(ACTION, 512, rng))
    one = batch_of(observation, 1, rng)
    policies = {name: build(*variant, observation, args.random_shift) for name, variant in VARIANTS.items()}
    train_rates: dict[str, list[float]] = {name: [] for name in VARIANTS}
    latencies: dict[str, list[float]] = {name: [] for name in VARIANTS}
    for round_ in range(args.rounds):
        for name, policy in policies.items():
            history = stochact.train(policy, demos, steps=args.steps, batch_size=BATCH, seed=round_, progress=False, log_every=args.steps)
            train_rates[name].append(history[-1]["samples_per_s"])
            latencies[name].append(batch1_latency_s(policy, one, args.latency_repeats))
    medians = {name: statistics.median(rates) for name, rates in train_rates.items()}
    for name in VARIANTS:
        common = {"variant": name, "cnn": VARIANTS[name][0], "rounds": args.rounds, "batch": BATCH, "random_shift": args.random_shift,
                  "image_size": args.image_size}
        print(json.dumps({"figure": "train_samples_per_s", "value": round(medians[name], 1), **common}), flush=True)
        print(json.dumps({"figure": "latency_batch1_ms", "value": round(statistics.median(latencies[name]) * 1e3, 3), **common}), flush=True)
    speedups = {name: round(rate / medians["baseline"], 2) for name, rate in medians.items()}
    print(json.dumps({"figure": "train_speedup_over_baseline", **speedups, "target_compact": ">= 4"}), flush=True)


if __name__ == "__main__":
    main()

"""Small multimodal problems whose true p(a|o) is known, for tests and the quick demo.

- `obstacle`: the paper's Fig. 1. In front of the obstacle the expert goes RIGHT or DOWN (50/50); an independent
  policy also emits (RIGHT, DOWN) into the obstacle and (HOLD, HOLD).
- `matched_motors`: continuous (left, right) PWM pairs on a matched-motor curve, at a random speed; left and right
  drawn independently fall off the curve, and the car veers.
- `xor`: three binary dimensions with a_3 = a_1 XOR a_2 (XNOR for negative observations). Every pair of dimensions
  is independent, only the triple is not: pairwise checks miss it, a joint model must not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces

from stochact.analysis.fidelity import (
    DEFAULT_TOLERANCE,
    continuous_off_support_rate,
    energy_distance,
    off_support_rate,
    total_variation,
)
from stochact.data.demonstrations import Demonstrations

# Categorical index of a move: 0 = -1, 1 = hold, 2 = +1 (the arm tasks' convention).
HOLD, PLUS = 1, 2
RIGHT, DOWN = (PLUS, HOLD), (HOLD, PLUS)  # (x, y) moves; y grows downwards, as in image coordinates
DIAGONAL = (PLUS, PLUS)


@dataclass
class SyntheticProblem:
    """Demonstrations plus the ground truth they were drawn from."""

    name: str
    observation_space: spaces.Box
    action_space: spaces.Space
    demonstrations: Demonstrations
    probes: np.ndarray
    """Observations (M, obs_dim) at which fidelity is measured, away from region boundaries."""
    draw: Callable[[np.ndarray, np.random.Generator], np.ndarray]
    """Expert actions for a batch of observations, one each."""
    distribution: Callable[[np.ndarray], dict[tuple, float]] | None = None
    """Exact p(a|o) for one observation (discrete problems)."""

    @property
    def discrete(self) -> bool:
        return self.distribution is not None

    def measure(self, policy, samples_per_probe: int = 500, seed: int = 0) -> dict[str, float]:
        """Joint fidelity of `policy`: TV or energy distance and the off-support rate, averaged over the probes, and
        the worst probe's (`tv_max`, `energy_distance_max`, `off_support_max`)."""
        generator = torch.Generator().manual_seed(seed)
        rng = np.random.default_rng(seed)
        distances, off_support = [], []
        for probe in self.probes:
            batch = np.repeat(probe[None], samples_per_probe, axis=0).astype(np.float32)
            samples = np.asarray(policy.sample(batch, generator=generator))
            if self.discrete:
                target = self.distribution(probe)
                distances.append(total_variation(samples, target))
                off_support.append(off_support_rate(samples, target))
            else:
                reference = self.draw(np.repeat(probe[None], 2000, axis=0), rng)
                distances.append(energy_distance(samples, reference[:samples_per_probe]))
                off_support.append(continuous_off_support_rate(samples, reference, DEFAULT_TOLERANCE))
        name = "tv" if self.discrete else "energy_distance"
        return {
            name: float(np.mean(distances)),
            "off_support": float(np.mean(off_support)),
            f"{name}_max": float(np.max(distances)),
            "off_support_max": float(np.max(off_support)),
        }


def _uniform_obs(rng: np.random.Generator, n: int, low: float, high: float, dim: int) -> np.ndarray:
    return rng.uniform(low, high, size=(n, dim)).astype(np.float32)


def obstacle(num_samples: int = 2000, seed: int = 0) -> SyntheticProblem:
    """o = (x, y) in the unit square; the obstacle faces the expert where x + y < 1."""

    def distribution(o: np.ndarray) -> dict[tuple, float]:
        return {RIGHT: 0.5, DOWN: 0.5} if o[0] + o[1] < 1 else {DIAGONAL: 1.0}

    def draw(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        facing = obs[:, 0] + obs[:, 1] < 1
        choice = np.where(rng.random(len(obs)) < 0.5, 0, 1)
        modes = np.array([RIGHT, DOWN])[choice]
        return np.where(facing[:, None], modes, np.array(DIAGONAL)).astype(np.int64)

    rng = np.random.default_rng(seed)
    obs = _uniform_obs(rng, num_samples, 0.0, 1.0, 2)
    probes = _uniform_obs(rng, 400, 0.0, 1.0, 2)
    probes = probes[np.abs(probes.sum(axis=1) - 1) > 0.15][:32]
    return SyntheticProblem(
        "obstacle",
        spaces.Box(0.0, 1.0, (2,), np.float32),
        spaces.MultiDiscrete([3, 3]),
        Demonstrations(obs, draw(obs, rng)),
        probes,
        draw,
        distribution,
    )


def _matched_right(left: np.ndarray, context: np.ndarray) -> np.ndarray:
    """The right-wheel PWM that matches `left` on a car whose right motor is stronger and non-linear."""
    return np.clip(0.06 + 0.82 * left**1.3 + 0.05 * context, 0.0, 1.0)


def matched_motors(num_samples: int = 2000, seed: int = 0) -> SyntheticProblem:
    """o = a scalar context in [-1, 1] that shifts the curve; a = (left, right) at a speed drawn in [0.25, 0.95]."""

    def draw(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        left = rng.uniform(0.25, 0.95, size=len(obs))
        return np.stack([left, _matched_right(left, obs[:, 0])], axis=1).astype(np.float32)

    rng = np.random.default_rng(seed)
    obs = _uniform_obs(rng, num_samples, -1.0, 1.0, 1)
    return SyntheticProblem(
        "matched_motors",
        spaces.Box(-1.0, 1.0, (1,), np.float32),
        spaces.Box(0.0, 1.0, (2,), np.float32),
        Demonstrations(obs, draw(obs, rng)),
        np.linspace(-0.9, 0.9, 8, dtype=np.float32)[:, None],
        draw,
    )


def xor(num_samples: int = 2000, seed: int = 0) -> SyntheticProblem:
    """o = a scalar in [-1, 1]; a_1, a_2 fair coins, a_3 = a_1 XOR a_2 for o >= 0 and XNOR for o < 0."""

    def distribution(o: np.ndarray) -> dict[tuple, float]:
        flip = 1 if o[0] < 0 else 0
        return {(a, b, (a ^ b) ^ flip): 0.25 for a in (0, 1) for b in (0, 1)}

    def draw(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        first = rng.integers(0, 2, size=(len(obs), 2))
        third = first[:, 0] ^ first[:, 1] ^ (obs[:, 0] < 0).astype(np.int64)
        return np.column_stack([first, third]).astype(np.int8)

    rng = np.random.default_rng(seed)
    obs = _uniform_obs(rng, num_samples, -1.0, 1.0, 1)
    probes = np.array([[-0.8], [-0.5], [-0.2], [0.2], [0.5], [0.8]], dtype=np.float32)
    return SyntheticProblem(
        "xor",
        spaces.Box(-1.0, 1.0, (1,), np.float32),
        spaces.MultiBinary(3),
        Demonstrations(obs, draw(obs, rng)),
        probes,
        draw,
        distribution,
    )


PROBLEMS: dict[str, Callable[..., SyntheticProblem]] = {
    "obstacle": obstacle,
    "matched_motors": matched_motors,
    "xor": xor,
}

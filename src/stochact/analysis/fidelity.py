"""How faithfully a policy reproduces the joint action distribution, not just its marginals.

Discrete: total variation between the empirical joint distribution of sampled actions and a known one, and the
off-support rate (samples the known distribution gives probability zero: combinations no expert made).
Continuous: the energy distance between sample sets (Szekely & Rizzo), and off-support as the fraction of samples
farther than a tolerance from every reference sample.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

DEFAULT_TOLERANCE = 0.05
"""Off-support tolerance for continuous actions, in action units (5% of a [0, 1] PWM range)."""


def _rows(samples: np.ndarray) -> list[tuple]:
    samples = np.asarray(samples)
    if samples.ndim == 1:
        samples = samples[:, None]
    if samples.ndim != 2 or len(samples) == 0:
        raise ValueError(f"samples must be a non-empty (N, D) array, got shape {samples.shape}")
    return [tuple(int(v) for v in row) for row in samples]


def total_variation(samples: np.ndarray, target: dict[tuple, float]) -> float:
    """0.5 * sum |p_hat(a) - p(a)| over joint actions; 0 = identical, 1 = disjoint."""
    rows = _rows(samples)
    counts = Counter(rows)
    total = sum(target.values())
    if total <= 0:
        raise ValueError("target distribution has no mass")
    keys = set(counts) | {tuple(int(v) for v in k) for k in target}
    normalized = {tuple(int(v) for v in k): p / total for k, p in target.items()}
    return 0.5 * sum(abs(counts.get(k, 0) / len(rows) - normalized.get(k, 0.0)) for k in keys)


def off_support_rate(samples: np.ndarray, target: dict[tuple, float]) -> float:
    """Fraction of samples the target distribution gives probability zero."""
    rows = _rows(samples)
    support = {tuple(int(v) for v in k) for k, p in target.items() if p > 0}
    return sum(row not in support for row in rows) / len(rows)


def energy_distance(x: np.ndarray, y: np.ndarray) -> float:
    """2 E|X-Y| - E|X-X'| - E|Y-Y'| (>= 0, 0 iff the distributions agree), from samples (N, D) and (M, D)."""
    x = np.asarray(x, dtype=np.float64).reshape(len(x), -1)
    y = np.asarray(y, dtype=np.float64).reshape(len(y), -1)
    if x.shape[1] != y.shape[1] or len(x) < 2 or len(y) < 2:
        raise ValueError(f"need two sample sets of >= 2 rows with equal width, got {x.shape} and {y.shape}")

    def mean_distance(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1).mean())

    return max(0.0, 2 * mean_distance(x, y) - mean_distance(x, x) - mean_distance(y, y))


def continuous_off_support_rate(samples: np.ndarray, reference: np.ndarray, tolerance: float = DEFAULT_TOLERANCE) -> float:
    """Fraction of samples whose nearest reference sample is farther than `tolerance` (Euclidean)."""
    samples = np.asarray(samples, dtype=np.float64).reshape(len(samples), -1)
    reference = np.asarray(reference, dtype=np.float64).reshape(len(reference), -1)
    nearest = np.linalg.norm(samples[:, None, :] - reference[None, :, :], axis=-1).min(axis=1)
    return float((nearest > tolerance).mean())

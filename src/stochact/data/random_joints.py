"""Random ground-truth problems, so that a head is measured on joints nobody picked by hand.

- `random_categorical_joint`: a few one-hot observations, each with its own joint distribution over a MultiDiscrete
  action: 1 to `max_modes` distinct joint actions with Dirichlet weights. Where two modes differ in more than one
  dimension, the product of the marginals puts mass on combinations outside the support. With `independent=True`
  each observation's joint is instead the product of its marginals (and stochastic), the case where an
  independent-dimension head is exact.
- `random_continuous_joint`: the same over a Box action in 2-D or 3-D: each observation's actions come from 1 to
  `max_modes` well-separated components, each a small Gaussian blob or a thin line segment.
"""

from __future__ import annotations

import math
from itertools import product

import numpy as np
from gymnasium import spaces

from stochact.data.demonstrations import Demonstrations
from stochact.data.synthetic import SyntheticProblem


def _one_hot_observations(rng: np.random.Generator, num_observations: int, num_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """(which observation each sample is, the one-hot observations (num_samples, num_observations))."""
    which = rng.integers(0, num_observations, size=num_samples)
    return which, np.eye(num_observations, dtype=np.float32)[which]


def random_categorical_joint(
    seed: int,
    nvec: tuple[int, ...] = (3, 3, 3, 2),
    num_observations: int = 3,
    max_modes: int = 4,
    num_samples: int = 3000,
    independent: bool = False,
) -> SyntheticProblem:
    """A random p(a|o) over MultiDiscrete(nvec) for `num_observations` one-hot observations.

    `independent=True`: per observation, each dimension draws 1 to min(its size, `max_modes`) categories with
    Dirichlet weights on its own (at least one dimension two or more, so every observation is stochastic) and the
    joint is their product."""
    if independent and max(nvec) < 2:
        raise ValueError(f"an independent stochastic joint needs a dimension with >= 2 categories, got nvec={nvec}")
    rng = np.random.default_rng(seed)
    tables = [_product_table(rng, nvec, max_modes) if independent else _mixture_table(rng, nvec, max_modes)
              for _ in range(num_observations)]

    def lookup(o: np.ndarray) -> dict[tuple, float]:
        return tables[int(np.argmax(o))]

    def draw(obs: np.ndarray, draw_rng: np.random.Generator) -> np.ndarray:
        rows = []
        for o in obs:
            table = lookup(o)
            keys = list(table)
            rows.append(keys[draw_rng.choice(len(keys), p=np.array([table[k] for k in keys]))])
        return np.array(rows, dtype=np.int64)

    which, obs = _one_hot_observations(rng, num_observations, num_samples)
    return SyntheticProblem(
        f"categorical_{'product' if independent else 'joint'}_{seed}",
        spaces.Box(0.0, 1.0, (num_observations,), np.float32),
        spaces.MultiDiscrete(list(nvec)),
        Demonstrations(obs, draw(obs, rng)),
        np.eye(num_observations, dtype=np.float32),
        draw,
        lookup,
    )


def _mixture_table(rng: np.random.Generator, nvec: tuple[int, ...], max_modes: int) -> dict[tuple, float]:
    """1 to `max_modes` distinct joint actions with Dirichlet weights."""
    joint = np.array(list(product(*[range(n) for n in nvec])))
    modes = joint[rng.choice(len(joint), size=rng.integers(1, max_modes + 1), replace=False)]
    weights = rng.dirichlet(np.ones(len(modes)))
    return {tuple(int(v) for v in mode): float(w) for mode, w in zip(modes, weights)}


def _product_table(rng: np.random.Generator, nvec: tuple[int, ...], max_modes: int) -> dict[tuple, float]:
    """The product of one random marginal per dimension, at least one of them on two or more categories."""
    wide = rng.choice(np.flatnonzero(np.array(nvec) >= 2))  # the dimension that is sure to vary
    marginals = []
    for d, n in enumerate(nvec):
        fewest = 2 if d == wide else 1
        values = rng.choice(n, size=rng.integers(fewest, min(n, max_modes) + 1), replace=False)
        marginals.append(dict(zip((int(v) for v in values), rng.dirichlet(np.ones(len(values))))))
    return {
        key: float(math.prod(marginals[d][v] for d, v in enumerate(key)))
        for key in product(*[sorted(m) for m in marginals])
    }


def independent_off_support(table: dict[tuple, float]) -> float:
    """The mass the product of `table`'s marginals puts outside its support: what independent sampling gets wrong."""
    support = [k for k, p in table.items() if p > 0]
    width = len(support[0])
    marginals = [dict() for _ in range(width)]
    for key in support:
        for i, value in enumerate(key):
            marginals[i][value] = marginals[i].get(value, 0.0) + table[key]
    inside = sum(math.prod(marginals[i][v] for i, v in enumerate(key)) for key in support)
    return max(0.0, 1.0 - inside)


def random_continuous_joint(
    seed: int,
    action_dim: int = 2,
    num_observations: int = 3,
    max_modes: int = 4,
    num_samples: int = 3000,
    separation: float = 0.5,
) -> SyntheticProblem:
    """A random p(a|o) over Box(-1, 1, (action_dim,)): per observation, components whose centres lie at least
    `separation` apart; a blob has std 0.04, a line segment of length 0.3-0.5 has std 0.01 across it."""
    rng = np.random.default_rng(seed)
    mixtures = []
    for _ in range(num_observations):
        centres: list[np.ndarray] = []
        num_modes = rng.integers(1, max_modes + 1)
        while len(centres) < num_modes:
            candidate = rng.uniform(-0.65, 0.65, size=action_dim)
            if all(np.linalg.norm(candidate - c) >= separation for c in centres):
                centres.append(candidate)
        components = []
        for centre in centres:
            direction = rng.normal(size=action_dim)
            direction /= np.linalg.norm(direction)
            is_line = bool(rng.random() < 0.5)
            half_length = rng.uniform(0.15, 0.25) if is_line else 0.0
            components.append((centre, direction * half_length, 0.01 if is_line else 0.04))
        mixtures.append((components, rng.dirichlet(np.ones(len(components)))))

    def draw(obs: np.ndarray, draw_rng: np.random.Generator) -> np.ndarray:
        out = np.empty((len(obs), action_dim), dtype=np.float32)
        for row, o in enumerate(obs):
            components, weights = mixtures[int(np.argmax(o))]
            centre, half_segment, std = components[draw_rng.choice(len(components), p=weights)]
            along = draw_rng.uniform(-1.0, 1.0)
            out[row] = centre + along * half_segment + std * draw_rng.normal(size=action_dim)
        return np.clip(out, -1.0, 1.0)

    which, obs = _one_hot_observations(rng, num_observations, num_samples)
    return SyntheticProblem(
        f"continuous_joint_{action_dim}d_{seed}",
        spaces.Box(0.0, 1.0, (num_observations,), np.float32),
        spaces.Box(-1.0, 1.0, (action_dim,), np.float32),
        Demonstrations(obs, draw(obs, rng)),
        np.eye(num_observations, dtype=np.float32),
        draw,
    )

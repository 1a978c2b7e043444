"""The demonstrator interface shared by every task's scripted expert.

A demonstrator reads the simulator state of the env it is bound to (never only the observation). The arm
demonstrators are Markov in that state: the next action is a function of the state and fresh randomness, which
makes `action_distribution()` exact and lets evaluation ask what the expert would do in states a learned policy
visits. The car demonstrators also keep a per-episode style (speed, how eagerly they correct), like the different
people who drove the real car, and the Fetch Push demonstrator keeps a per-episode route (its `mode`); their
`sample(n)` draws a fresh style per row, i.e. the spread across demonstrations.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np


class Expert(abc.ABC):
    """A seeded, stochastic demonstrator for one task."""

    def __init__(self, env: gymnasium.Env, seed: int | None = None):
        self.env = env.unwrapped
        self.np_random = np.random.default_rng(seed)

    def reset(self) -> None:
        """Called after `env.reset()`; forget anything tied to the previous episode."""

    @classmethod
    def settings(cls) -> dict[str, float]:
        """The demonstrator's numeric settings (its upper-case class constants) and their defaults."""
        return {
            name: value for klass in reversed(cls.__mro__) for name, value in vars(klass).items()
            if name.isupper() and isinstance(value, (int, float)) and not isinstance(value, bool)
        }

    def configure(self, options: Mapping[str, Any]) -> Expert:
        """Override settings for this demonstrator only (e.g. {"OVERSHOOT": 0.5}); returns it."""
        known = self.settings()
        for name, value in options.items():
            if name not in known:
                raise ValueError(
                    f"{type(self).__name__} has no setting {name!r}; its settings: {', '.join(sorted(known)) or 'none'}"
                )
            whole = isinstance(known[name], int)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or (
                whole and value != int(value)
            ):
                kind = "a whole number" if whole else "a finite number"
                raise ValueError(f"{type(self).__name__} setting {name} must be {kind}, got {value!r}")
            setattr(self, name, int(value) if whole else float(value))
        return self

    @property
    def mode(self) -> str | None:
        """The mode this demonstration committed to in `reset()`, for a demonstrator that picks one per
        episode; None where the env's info reports the mode (or there is none)."""
        return None

    def act(self) -> np.ndarray:
        """The demonstrator's next action in the env's current state."""
        return self.sample(1)[0]

    def sample(self, n: int) -> np.ndarray:
        """`n` independent draws of the next action in the current state, shape (n, action_dim)."""
        table = self.action_distribution()
        actions = list(table)
        probs = np.array([table[a] for a in actions], dtype=np.float64)
        picks = self.np_random.choice(len(actions), size=n, p=probs / probs.sum())
        dtype = self.env.action_space.dtype
        return np.array([actions[i] for i in picks], dtype=dtype).reshape(n, -1)

    def action_distribution(self) -> dict[tuple, float]:
        """Exact {joint action tuple: probability} in the current state (discrete actions only)."""
        raise NotImplementedError(
            f"{type(self).__name__} has continuous actions; use sample(n) for draws of its next action"
        )


def independent_marginals(draws: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action whose dimensions come from different joint draws (n, D): each column permuted on its
    own, then the first row. It keeps every per-dimension marginal and breaks their dependence, the
    baseline an independent-dimension policy reproduces at best."""
    return rng.permuted(np.asarray(draws), axis=0)[0]

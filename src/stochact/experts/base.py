"""The demonstrator interface shared by every task's scripted expert.

A demonstrator reads the simulator state of the env it is bound to (never only the observation) and
is Markov in that state: its next action is a function of the state and fresh randomness. That makes
`action_distribution()` exact for discrete tasks and lets evaluation ask the expert what it would do
in states that a learned policy visits.
"""

from __future__ import annotations

import abc

import gymnasium
import numpy as np


class Expert(abc.ABC):
    """A seeded, stochastic demonstrator for one task."""

    def __init__(self, env: gymnasium.Env, seed: int | None = None):
        self.env = env.unwrapped
        self.np_random = np.random.default_rng(seed)

    def reset(self) -> None:
        """Called after `env.reset()`; forget anything tied to the previous episode."""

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

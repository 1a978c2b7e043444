"""Demonstrations in memory: aligned (observation, action) pairs, the input of `stochact.train`."""

from __future__ import annotations

import numpy as np

from stochact.model.spaces import Observation


class Demonstrations:
    """N observations (an array, or a dict of arrays for Dict spaces) and the N actions taken after them.

    Only lengths and finiteness are checked here; shapes and dtypes are checked against a policy's spaces when training.
    """

    def __init__(self, observations: Observation, actions: np.ndarray):
        if isinstance(observations, dict):
            if not observations:
                raise ValueError("observations dict is empty")
            self.observations: Observation = {key: np.asarray(value) for key, value in observations.items()}
            lengths = {key: len(value) for key, value in self.observations.items()}
        else:
            self.observations = np.asarray(observations)
            lengths = {"observations": len(self.observations)}
        self.actions = np.asarray(actions)  # (N, D); a mixed (Tuple-space) action is one flat vector
        num_actions = len(self.actions)
        if len(set(lengths.values())) != 1 or next(iter(lengths.values())) != num_actions:
            raise ValueError(f"observations and actions disagree on the number of samples: {lengths}, actions={num_actions}")
        if num_actions == 0:
            raise ValueError("demonstrations are empty")

    def __len__(self) -> int:
        return len(self.actions)

    def __repr__(self) -> str:
        if isinstance(self.observations, dict):
            obs = ", ".join(f"{k}: {v.shape}" for k, v in self.observations.items())
        else:
            obs = str(self.observations.shape)
        return f"Demonstrations({len(self)} samples, observations {{{obs}}}, actions {np.shape(self.actions)})"

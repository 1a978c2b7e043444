"""The policy's own previous actions as an input, for a demonstrator whose choice no observation shows again.

A demonstrator that picks a style once per episode (the car's driver holds one speed for the whole run) leaves no
trace of it in an observation that reads nothing while the car drives straight. A policy that draws its action
afresh every step then averages the styles away, and no memory of observations can recover what none of them
showed. With `EncoderConfig.previous_actions` K > 0 the encoder also reads the episode's last K actions, most
recent first, each in the model layout (`stochact.model.spaces.ActionSpec`) followed by a flag that it exists
(zeros before the episode's first step). Training takes them from the demonstrations; at rollout the actor feeds
back the actions it executed (`PreviousActions`), so the policy keeps the choice it made.

The price is the copycat trap (Wen et al. 2020, de Haan et al.'s causal confusion): a policy that sees its last
action can learn to repeat it where it should react to the observation, so this is an option, not the default.
"""

from __future__ import annotations

import numpy as np
import torch

from stochact.model.encoders import PREVIOUS_ACTIONS
from stochact.model.history import episode_bounds

__all__ = ["PREVIOUS_ACTIONS", "PreviousActions", "demonstrated_previous_actions"]


def demonstrated_previous_actions(actions: torch.Tensor, episode_index: np.ndarray, previous_actions: int) -> torch.Tensor:
    """(N, K * (D + 1)) inputs of every dataset row from the model-layout actions (N, D): the K actions before it in
    its own episode, most recent first, each followed by 1, and zeros where the episode began fewer than K steps
    before."""
    first_row, _ = episode_bounds(episode_index)
    rows = np.arange(len(actions))[:, None] - np.arange(1, previous_actions + 1)  # (N, K): t - 1 .. t - K
    exists = torch.as_tensor(rows >= first_row[:, None], device=actions.device)  # (N, K)
    earlier = actions[torch.as_tensor(np.maximum(rows, 0), device=actions.device)].float()  # (N, K, D)
    flags = exists.unsqueeze(-1).float()
    return (torch.cat([earlier, torch.ones_like(flags)], dim=-1) * flags).flatten(1)


class PreviousActions:
    """The last K executed actions of each of `num_envs` env slots, in the layout training reads them."""

    def __init__(self, previous_actions: int, action_dims: int, num_envs: int):
        self._values = np.zeros((num_envs, previous_actions, action_dims + 1), dtype=np.float32)

    def reset(self, slot: int) -> None:
        """`slot`'s env starts a new episode: no action precedes its next step."""
        self._values[slot] = 0.0

    def record(self, actions: np.ndarray) -> None:
        """Append the model-layout actions (num_envs, D) every slot executed this step."""
        self._values[:, 1:] = self._values[:, :-1]
        self._values[:, 0, :-1] = actions
        self._values[:, 0, -1] = 1.0

    def inputs(self, slots: list[int]) -> np.ndarray:
        """The encoder's previous-actions inputs of `slots`, (len(slots), K * (D + 1))."""
        return self._values[slots].reshape(len(slots), -1)

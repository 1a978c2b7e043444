"""An exponential moving average (EMA) of a policy's weights, the policy that training hands back when asked for one.

With 15 demonstrations and a constant learning rate, the last Adam step decides a lot: two seeds of one setting can
end far apart in success (docs/results/README.md, "From pixels"). Averaging the weights over the last few hundred
steps (as image policies such as Diffusion Policy do) smooths that out at no training cost. The average starts as a copy of the weights, and its
decay warms up as min(decay, (1 + n) / (10 + n)) after n updates, so that the untrained initial weights do not linger
in it. Only parameters are averaged; buffers (the normalisation statistics, fitted before training) are copied.
"""

from __future__ import annotations

import torch
from torch.optim.swa_utils import AveragedModel

from stochact.model.policy import Policy


def check_decay(decay: float, name: str = "ema_decay") -> None:
    if not 0.0 < decay < 1.0:
        raise ValueError(f"{name} must be in (0, 1), got {decay}")


class WeightAverage:
    """The moving average of `policy`'s parameters; `average` is a full `Policy` holding it."""

    def __init__(self, policy: Policy, decay: float):
        check_decay(decay)
        self.decay = decay
        self._updates = 0  # AveragedModel's n_averaged, kept on the host: reading that tensor would sync a GPU
        self._model = AveragedModel(policy, avg_fn=self._blend, use_buffers=False)

    def _blend(self, averaged: torch.Tensor, current: torch.Tensor, _updates: torch.Tensor) -> torch.Tensor:
        decay = min(self.decay, (1.0 + self._updates) / (10.0 + self._updates))
        return averaged + (current - averaged) * (1.0 - decay)

    @property
    def average(self) -> Policy:
        return self._model.module

    def update(self, policy: Policy) -> None:
        """Fold the policy's current parameters into the average (after each optimiser step)."""
        self._model.update_parameters(policy)
        self._updates += 1

    def copy_to(self, policy: Policy) -> None:
        """Give `policy` the averaged parameters."""
        with torch.no_grad():
            for target, averaged in zip(policy.parameters(), self.average.parameters()):
                target.copy_(averaged)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self._model.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self._model.load_state_dict(state)
        self._updates = int(self._model.n_averaged)

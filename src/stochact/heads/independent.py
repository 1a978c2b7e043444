"""The baseline: p(a|o) = prod_i p(a_i|o), each dimension sampled on its own (the paper's Eq. 1).

With modes (RIGHT, HOLD) and (HOLD, DOWN) this also emits (RIGHT, DOWN): the failure stochact exists to show.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from stochact.heads.base import Head, HeadConfig
from stochact.heads.distributions import Factorized
from stochact.spaces import ActionSpec


@dataclass
class IndependentConfig(HeadConfig):
    num_components: int = 4
    """Gaussian mixture components per continuous dimension (the paper's GMM baseline uses 4)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.num_components < 1:
            raise ValueError(f"num_components must be >= 1, got {self.num_components}")


class IndependentHead(Head):
    config_class = IndependentConfig

    def __init__(self, feature_dim: int, spec: ActionSpec, config: IndependentConfig):
        super().__init__(feature_dim, spec, config)
        self.distribution = Factorized(feature_dim, spec, config.hidden_sizes, config.num_components)

    def loss(self, features, actions, progress):
        nll = -self.distribution.log_prob(features, actions).mean()
        return nll, {"nll": nll.item()}

    def sample(self, features, generator=None):
        return self.distribution.sample(features, generator)

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.distribution.log_prob(features, actions)

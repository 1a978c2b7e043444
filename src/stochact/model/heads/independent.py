"""The baseline: p(a|o) = prod_i p(a_i|o), each dimension sampled on its own (the paper's Eq. 1).

With modes (RIGHT, HOLD) and (HOLD, DOWN) this also emits (RIGHT, DOWN): the failure stochact exists to show.
"""

from __future__ import annotations

import torch

from stochact.model.heads.base import BinsShown, Head
from stochact.model.heads.distributions import Factorized, MixtureConfig, settle_within_bin
from stochact.model.spaces import ActionSpec

IndependentConfig = MixtureConfig


class IndependentHead(Head):
    config_class = IndependentConfig
    takes_bins = True
    smooth_as_values = True

    def __init__(self, feature_dim: int, spec: ActionSpec, config: IndependentConfig):
        super().__init__(feature_dim, spec, config)
        self.distribution = Factorized(feature_dim, spec, config.hidden_sizes, config)

    @classmethod
    def settle(cls, config: IndependentConfig, spec: ActionSpec, shown: BinsShown) -> IndependentConfig:
        return settle_within_bin(config, shown, modelled=True)

    def initialize_from_data(self, actions: torch.Tensor) -> None:
        self.distribution.initialize_from_data(actions)

    def loss(self, features, actions, progress):
        nll = -self.distribution.log_prob(features, actions).mean()
        return nll, {"nll": nll.item()}

    def sample(self, features, generator=None):
        return self.distribution.sample(features, generator)

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.distribution.log_prob(features, actions)

    def mixture_parameters(self, features, actions, generator=None):
        return self.distribution.mixture_parameters(features)

"""An oracle for small spaces: one categorical over every joint action (the product of the dimensions' categories).

Exact and simple, but its output grows exponentially with the number of dimensions (the paper's 5^4 = 625
example), so it is limited to all-categorical actions with at most `MAX_JOINT_VALUES` joint values.
"""

from __future__ import annotations

import torch

from stochact.model.encoders import mlp
from stochact.model.heads.base import Head, HeadConfig
from stochact.model.heads.distributions import gumbel
from stochact.model.spaces import ActionSpec

MAX_JOINT_VALUES = 4096


class JointHead(Head):
    config_class = HeadConfig
    takes_bins = True

    def __init__(self, feature_dim: int, spec: ActionSpec, config: HeadConfig):
        super().__init__(feature_dim, spec, config)
        sizes = torch.tensor([d.size for d in spec.dims])
        # Mixed-radix place values: joint index = sum_i a_i * radix_i.
        radix = torch.cumprod(torch.cat([torch.ones(1, dtype=sizes.dtype), sizes.flip(0)[:-1]]), 0).flip(0)
        self.register_buffer("sizes", sizes, persistent=False)
        self.register_buffer("radix", radix, persistent=False)
        self.net = mlp([feature_dim, *config.hidden_sizes, spec.num_joint_values])

    @classmethod
    def check_supported(cls, spec: ActionSpec) -> None:
        if not spec.all_categorical:
            raise ValueError(
                "the joint head needs an all-categorical action space; bin continuous dimensions "
                "(continuous='bins') or use autoregressive"
            )
        if spec.num_joint_values > MAX_JOINT_VALUES:
            raise ValueError(
                f"the joint head supports at most {MAX_JOINT_VALUES} joint actions, this space has {spec.num_joint_values}"
            )

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        index = (actions.long() * self.radix).sum(dim=1)
        return torch.log_softmax(self.net(features), dim=-1).gather(1, index.unsqueeze(1)).squeeze(1)

    def loss(self, features, actions, progress):
        nll = -self.log_prob(features, actions).mean()
        return nll, {"nll": nll.item()}

    def sample(self, features, generator=None):
        logits = self.net(features)
        index = (logits + gumbel(tuple(logits.shape), generator, logits.device)).argmax(dim=-1, keepdim=True)
        return ((index // self.radix) % self.sizes).float()

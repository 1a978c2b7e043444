"""Where most users start: regress the mean (MSE) for continuous dimensions, take the argmax for categorical ones.

It never samples, so it averages modes (continuous) or always picks the most frequent one (categorical).
`log_prob` is the classifier's likelihood and exists only for all-categorical actions.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from stochact.model.encoders import mlp
from stochact.model.heads.base import Head, HeadConfig
from stochact.model.spaces import ActionSpec


class DeterministicHead(Head):
    config_class = HeadConfig

    def __init__(self, feature_dim: int, spec: ActionSpec, config: HeadConfig):
        super().__init__(feature_dim, spec, config)
        self.sizes = [d.size if d.kind == "categorical" else 1 for d in spec.dims]
        self.net = mlp([feature_dim, *config.hidden_sizes, sum(self.sizes)])

    def loss(self, features, actions, progress):
        outputs = self.net(features).split(self.sizes, dim=-1)
        terms = [
            F.cross_entropy(out, actions[:, i].long()) if d.kind == "categorical" else F.mse_loss(out[:, 0], actions[:, i])
            for i, (d, out) in enumerate(zip(self.spec.dims, outputs))
        ]
        return torch.stack(terms).sum(), {}

    def sample(self, features, generator=None):
        outputs = self.net(features).split(self.sizes, dim=-1)
        return torch.stack(
            [out.argmax(-1).float() if d.kind == "categorical" else out[:, 0] for d, out in zip(self.spec.dims, outputs)],
            dim=1,
        )

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        if not self.spec.all_categorical:
            raise NotImplementedError("the deterministic head has a likelihood only for all-categorical actions")
        outputs = self.net(features).split(self.sizes, dim=-1)
        return sum(-F.cross_entropy(out, actions[:, i].long(), reduction="none") for i, out in enumerate(outputs))

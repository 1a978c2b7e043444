"""p(a|o) = prod_i p(a_i | a_<i, o), PixelCNN-style (the paper's Eq. 4).

Training feeds the expert's earlier dimensions (teacher forcing), so every dimension's loss is computed in one
pass. Sampling goes one dimension after another, but only a small per-dimension MLP runs sequentially: the encoder
and every dimension's feature projection run once per observation (one matmul), which keeps inference close to
the independent head's cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from stochact.encoders import mlp
from stochact.heads.base import Head
from stochact.heads.distributions import dim_log_prob, dim_sample, param_size
from stochact.heads.independent import IndependentConfig
from stochact.spaces import ActionSpec


@dataclass
class AutoregressiveConfig(IndependentConfig):
    order: tuple[int, ...] | None = None
    """Order in which dimensions are generated; None = the action space's order. Any order is exact in principle."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.order is not None:
            self.order = tuple(int(i) for i in self.order)


class AutoregressiveHead(Head):
    config_class = AutoregressiveConfig

    def __init__(self, feature_dim: int, spec: ActionSpec, config: AutoregressiveConfig):
        super().__init__(feature_dim, spec, config)
        order = config.order if config.order is not None else tuple(range(len(spec)))
        if sorted(order) != list(range(len(spec))):
            raise ValueError(f"order must be a permutation of 0..{len(spec) - 1}, got {order}")
        self.order = order
        dims = [spec.dims[i] for i in order]
        widths = [d.size if d.kind == "categorical" else 1 for d in dims]
        hidden = config.hidden_sizes[0]
        self.hidden = hidden
        # Layer 1 of every dimension's MLP, split into a feature part (computed once) and a previous-actions part.
        self.from_features = nn.Linear(feature_dim, hidden * len(dims))
        self.from_previous = nn.ModuleList(
            [nn.Linear(sum(widths[:k]), hidden, bias=False) for k in range(1, len(dims))]
        )
        self.outputs = nn.ModuleList(
            [mlp([hidden, *config.hidden_sizes[1:], param_size(d, config.num_components)]) for d in dims]
        )
        self.dims = dims

    def _encode(self, k: int, value: torch.Tensor) -> torch.Tensor:
        """The network input for the value of the k-th generated dimension, (B,) -> (B, width)."""
        dim = self.dims[k]
        return F.one_hot(value.long(), dim.size).float() if dim.kind == "categorical" else value.unsqueeze(-1)

    def _params(self, k: int, projected: torch.Tensor, previous: list[torch.Tensor]) -> torch.Tensor:
        pre = projected[:, k * self.hidden : (k + 1) * self.hidden]
        if k > 0:
            pre = pre + self.from_previous[k - 1](torch.cat(previous, dim=1))
        return self.outputs[k](F.relu(pre))

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        projected = self.from_features(features)  # (B, D * hidden)
        ordered = actions[:, list(self.order)]
        previous = [self._encode(k, ordered[:, k]) for k in range(len(self.dims))]  # teacher forcing
        return sum(
            dim_log_prob(d, self._params(k, projected, previous[:k]), ordered[:, k]) for k, d in enumerate(self.dims)
        )

    def loss(self, features, actions, progress):
        nll = -self.log_prob(features, actions).mean()
        return nll, {"nll": nll.item()}

    def sample(self, features, generator=None):
        projected = self.from_features(features)
        previous: list[torch.Tensor] = []
        ordered: list[torch.Tensor] = []
        for k, dim in enumerate(self.dims):
            value = dim_sample(dim, self._params(k, projected, previous), generator)
            ordered.append(value)
            previous.append(self._encode(k, value))
        out = torch.empty(len(features), len(self.dims), device=features.device)
        out[:, list(self.order)] = torch.stack(ordered, dim=1)
        return out

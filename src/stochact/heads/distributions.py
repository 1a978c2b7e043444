"""Per-dimension distributions that every likelihood head builds on.

A categorical dimension is a softmax over its categories; a continuous dimension (normalised to zero mean and unit
std by the policy) is a K-component Gaussian mixture, the paper's GMM baseline. `Factorized` is p(a|x) = prod_i
p(a_i|x): the independent head with x = features, and the variational decoder with x = [features, z].
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from stochact.encoders import mlp
from stochact.spaces import ActionDim, ActionSpec

LOG_STD_MIN, LOG_STD_MAX = -7.0, 2.0


def uniform(shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    """U(0, 1) noise from `generator` (any device), on `device`, so a CPU generator seeds a CUDA policy too."""
    source = generator.device if generator is not None else device
    return torch.rand(shape, generator=generator, device=source).to(device)


def gumbel(shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    u = uniform(shape, generator, device).clamp(1e-10, 1.0 - 1e-7)
    return -torch.log(-torch.log(u))


def normal(shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
    """N(0, 1) noise by Box-Muller from `uniform`, for the same device independence."""
    u = uniform((2, *shape), generator, device).clamp_min(1e-10)
    return torch.sqrt(-2 * torch.log(u[0])) * torch.cos(2 * math.pi * u[1])


def param_size(dim: ActionDim, num_components: int) -> int:
    """Number of network outputs that parameterise one dimension."""
    return dim.size if dim.kind == "categorical" else 3 * num_components


def dim_log_prob(dim: ActionDim, params: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """log p(a_i = target) for one dimension; params (B, param_size), target (B,) -> (B,)."""
    if dim.kind == "categorical":
        return -F.cross_entropy(params, target.long(), reduction="none")
    logits, mean, log_std = params.chunk(3, dim=-1)  # each (B, K)
    log_std = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
    z = (target.unsqueeze(-1) - mean) / log_std.exp()
    log_normal = -0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)
    return torch.logsumexp(F.log_softmax(logits, dim=-1) + log_normal, dim=-1)


def dim_sample(dim: ActionDim, params: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """One draw per row; (B, param_size) -> (B,). Categorical by Gumbel-max, mixtures by component then Gaussian."""
    device = params.device
    if dim.kind == "categorical":
        return (params + gumbel(tuple(params.shape), generator, device)).argmax(dim=-1).float()
    logits, mean, log_std = params.chunk(3, dim=-1)
    component = (logits + gumbel(tuple(logits.shape), generator, device)).argmax(dim=-1, keepdim=True)
    mu = mean.gather(-1, component).squeeze(-1)
    sigma = log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).gather(-1, component).squeeze(-1).exp()
    return mu + sigma * normal((len(params),), generator, device)


def encoding_width(spec: ActionSpec) -> int:
    return sum(d.size if d.kind == "categorical" else 1 for d in spec.dims)


def encode_actions(spec: ActionSpec, actions: torch.Tensor) -> torch.Tensor:
    """Actions as network input: one-hot per categorical dimension, the value per continuous one. (B, D) -> (B, E)."""
    parts = [
        F.one_hot(actions[:, i].long(), d.size).float() if d.kind == "categorical" else actions[:, i : i + 1]
        for i, d in enumerate(spec.dims)
    ]
    return torch.cat(parts, dim=1)


class Factorized(nn.Module):
    """p(a | x) = prod_i p(a_i | x), all dimensions' parameters from one MLP."""

    def __init__(self, input_dim: int, spec: ActionSpec, hidden_sizes: tuple[int, ...], num_components: int):
        super().__init__()
        self.spec = spec
        self.sizes = [param_size(d, num_components) for d in spec.dims]
        self.net = mlp([input_dim, *hidden_sizes, sum(self.sizes)])

    def params(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net(x).split(self.sizes, dim=-1)

    def log_prob(self, x: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return sum(dim_log_prob(d, p, actions[:, i]) for i, (d, p) in enumerate(zip(self.spec.dims, self.params(x))))

    def sample(self, x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        return torch.stack([dim_sample(d, p, generator) for d, p in zip(self.spec.dims, self.params(x))], dim=1)

"""Per-dimension distributions that every likelihood head builds on.

A categorical dimension is a softmax over its categories; a continuous dimension (normalised to zero mean and unit
std by the policy) is a K-component Gaussian mixture, the paper's GMM baseline. `Factorized` is p(a|x) = prod_i
p(a_i|x): the independent head with x = features, and the variational decoder with x = [features, z].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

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


# At batch 1 much of sampling's cost is per-op overhead rather than arithmetic (issue 2), so the fast paths below
# draw every dimension's noise in one `uniform` call and transform it with a handful of in-place ops.


def noise_widths(dims: list[ActionDim], num_components: int) -> list[int]:
    """Gumbel columns per dimension: its categories, or its mixture components (plus one N(0, 1) draw each)."""
    return [d.size if d.kind == "categorical" else num_components for d in dims]


def draw_noise(
    dims: list[ActionDim], num_components: int, batch: int, generator: torch.Generator | None, device: torch.device
) -> tuple[tuple[torch.Tensor, ...], tuple[torch.Tensor, ...]]:
    """All the noise `sample_with_noise` needs for `dims`, from ONE uniform draw.

    Returns per-dimension Gumbel noise, each (B, width), and N(0, 1) noise, (B,) for each continuous dimension in
    order (an empty tuple when there is none).
    """
    widths = noise_widths(dims, num_components)
    num_normal = sum(d.kind != "categorical" for d in dims)
    u = uniform((batch, sum(widths) + 2 * num_normal), generator, device)  # (B, G + 2N)
    g = u[:, : sum(widths)] if num_normal else u
    g = g.clamp_(1e-10, 1.0 - 1e-7).log_().neg_().log_().neg_()  # Gumbel(0, 1), in place
    if not num_normal:
        return g.split(widths, dim=1), ()
    # Box-Muller, as in `normal`: sqrt(-2 log u1) * cos(2 pi u2).
    radius = u[:, sum(widths) : sum(widths) + num_normal].clamp_min(1e-10).log_().mul_(-2.0).sqrt_()  # (B, N)
    angle = u[:, sum(widths) + num_normal :].mul(2 * math.pi).cos_()  # (B, N)
    return g.split(widths, dim=1), radius.mul_(angle).unbind(1)


def sample_with_noise(dim: ActionDim, params: torch.Tensor, g: torch.Tensor, n: torch.Tensor | None) -> torch.Tensor:
    """One draw per row, (B, param_size) -> (B,), with the noise given: Gumbel `g` (B, width) and, for a mixture,
    N(0, 1) `n` (B,). Categorical by Gumbel-max; a mixture picks its component by Gumbel-max, then its Gaussian.

    Categorical dimensions return int64 indices (callers convert once for all dimensions); mixtures return floats.
    """
    if dim.kind == "categorical":
        return (params + g).argmax(dim=-1)
    k = g.shape[1]
    component = (params[:, :k] + g).argmax(dim=-1, keepdim=True)  # (B, 1)
    mu_log_std = params.view(len(params), 3, k)[:, 1:].gather(2, component.unsqueeze(1).expand(-1, 2, 1))  # (B, 2, 1)
    mu, log_std = mu_log_std.view(-1, 2).unbind(1)
    return torch.addcmul(mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp(), n)


def encoding_width(dims: Sequence[ActionDim]) -> int:
    return sum(d.size if d.kind == "categorical" else 1 for d in dims)


def encode_actions(dims: Sequence[ActionDim], actions: torch.Tensor) -> torch.Tensor:
    """Actions as network input: one-hot per categorical dimension, the value per continuous one. (B, D) -> (B, E)."""
    parts = [
        F.one_hot(actions[:, i].long(), d.size).float() if d.kind == "categorical" else actions[:, i : i + 1]
        for i, d in enumerate(dims)
    ]
    return torch.cat(parts, dim=1)


class Factorized(nn.Module):
    """p(a | x) = prod_i p(a_i | x), all dimensions' parameters from one MLP."""

    def __init__(self, input_dim: int, spec: ActionSpec, hidden_sizes: tuple[int, ...], num_components: int):
        super().__init__()
        self.spec = spec
        self.sizes = [param_size(d, num_components) for d in spec.dims]
        self.num_components = num_components
        self.net = mlp([input_dim, *hidden_sizes, sum(self.sizes)])

    def params(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net(x).split(self.sizes, dim=-1)

    def log_prob(self, x: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return sum(dim_log_prob(d, p, actions[:, i]) for i, (d, p) in enumerate(zip(self.spec.dims, self.params(x))))

    def sample(self, x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        dims = self.spec.dims
        gumbels, normals = draw_noise(dims, self.num_components, len(x), generator, x.device)
        normals = iter(normals)
        values = [
            sample_with_noise(d, p, g, None if d.kind == "categorical" else next(normals))
            for d, p, g in zip(dims, self.params(x), gumbels)
        ]
        return torch.stack(values, dim=1).float()  # (B, D); stack promotes int64 indices next to mixture values

"""Per-dimension distributions that every likelihood head builds on.

A categorical dimension is a softmax over its categories; a continuous dimension (normalised to zero mean and unit
std by the policy) is a K-component Gaussian mixture, the paper's GMM baseline. A binned smooth dimension whose
coordinates carry the position inside the bin (k + u, `stochact.model.action_bins`) also gets a Gaussian on u for
each bin, trained jointly with the bin's logit (Behavior Transformers' per-bin residuals): its likelihood is
p(k) N(u; mean_k, std_k), and a draw is k + u. `Factorized` is p(a|x) = prod_i p(a_i|x): the independent head with
x = features, and the variational decoder with x = [features, z].
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from stochact.model.action_bins import WITHIN_BIN_MAX, WITHIN_BIN_MIN
from stochact.model.encoders import mlp
from stochact.model.heads.base import BinsShown, HeadConfig
from stochact.model.spaces import ActionDim, ActionSpec

LOG_STD_MAX = 2.0


@dataclass
class MixtureConfig(HeadConfig):
    """Heads built on per-dimension distributions: how they model a continuous dimension that reaches them as a value
    (not binned)."""

    num_components: int = 4
    """Gaussian mixture components per continuous dimension (the paper's GMM baseline uses 4)."""
    min_std: float = 0.05
    """Floor on a component's std, in units of the dimension's demonstrated std (see `dim_log_prob`)."""
    low_noise: bool = False
    """Sample a component by its weight and return its mean (robomimic's `low_noise_eval`), not a draw from it."""
    top_p: float = 1.0
    """Nucleus sampling: each categorical choice (a category, a bin, a mixture component) is drawn from the most
    probable choices that make up this much of its mass; 1 samples the full distribution. A policy that samples a
    1%-likely wrong choice at each of 50 steps errs in 1 - 0.99^50 (about 40%) of episodes, where the demonstrator
    never did: truncating the tail drops the model's residual uncertainty and keeps every mode that carries real
    mass."""

    within_bin_dims: tuple[int, ...] | None = None
    """Binned dimensions (head layout) whose position inside the bin the head models. None: settled from the
    demonstrations before the head is built (the smooth dimensions under
    `stochact.model.action_bins.ActionConfig.within_bin="learned"`, none otherwise) and saved with the policy."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.within_bin_dims is not None:
            self.within_bin_dims = tuple(int(i) for i in self.within_bin_dims)
        if self.num_components < 1:
            raise ValueError(f"num_components must be >= 1, got {self.num_components}")
        if not 0 < self.top_p <= 1:
            raise ValueError(f"top_p must be in (0, 1], got {self.top_p}")
        if not 0 < self.min_std < 1:
            raise ValueError(f"min_std must be in (0, 1) (a fraction of the dimension's std), got {self.min_std}")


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


def dim_log_prob(dim: ActionDim, params: torch.Tensor, target: torch.Tensor, min_std: float) -> torch.Tensor:
    """log p(a_i = target) for one dimension; params (B, param_size), target (B,) -> (B,).

    Mixture components are no narrower than `min_std`: on data that sits on a few values a narrower component is a
    density spike whose likelihood grows without bound, and one off-atom sample then swings the loss by tens of nats.
    """
    if dim.kind == "categorical":
        return -F.cross_entropy(params, target.long(), reduction="none")
    logits, mean, log_std = params.chunk(3, dim=-1)  # each (B, K)
    log_std = log_std.clamp(math.log(min_std), LOG_STD_MAX)
    z = (target.unsqueeze(-1) - mean) / log_std.exp()
    log_normal = -0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)
    return torch.logsumexp(F.log_softmax(logits, dim=-1) + log_normal, dim=-1)


# At batch 1 much of sampling's cost is per-op overhead rather than arithmetic, so the fast paths below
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


def nucleus(logits: torch.Tensor, top_p: float) -> torch.Tensor:
    """`logits` (B, C) with every choice outside the smallest most-probable set of mass >= top_p set to -inf."""
    if top_p >= 1.0:
        return logits
    probs, order = torch.softmax(logits, dim=-1).sort(dim=-1, descending=True)
    outside_sorted = (probs.cumsum(dim=-1) - probs) >= top_p  # the mass before a choice already reaches top_p
    outside = torch.zeros_like(outside_sorted).scatter(-1, order, outside_sorted)
    return logits.masked_fill(outside, -math.inf)


def sample_with_noise(
    dim: ActionDim, params: torch.Tensor, g: torch.Tensor, n: torch.Tensor | None, config: MixtureConfig
) -> torch.Tensor:
    """One draw per row, (B, param_size) -> (B,), with the noise given: Gumbel `g` (B, width) and, for a mixture,
    N(0, 1) `n` (B,). Categorical by Gumbel-max; a mixture picks its component by Gumbel-max, then its Gaussian
    (`n` all zeros gives the component's mean: robomimic's low-noise evaluation).

    Categorical dimensions return int64 indices (callers convert once for all dimensions); mixtures return floats.
    """
    if dim.kind == "categorical":
        return (nucleus(params, config.top_p) + g).argmax(dim=-1)
    k = g.shape[1]
    component = (nucleus(params[:, :k], config.top_p) + g).argmax(dim=-1, keepdim=True)  # (B, 1)
    mu_log_std = params.view(len(params), 3, k)[:, 1:].gather(2, component.unsqueeze(1).expand(-1, 2, 1))  # (B, 2, 1)
    mu, log_std = mu_log_std.view(-1, 2).unbind(1)
    return torch.addcmul(mu, log_std.clamp(math.log(config.min_std), LOG_STD_MAX).exp(), n)


def settle_within_bin(config: MixtureConfig, shown: BinsShown, modelled: bool) -> MixtureConfig:
    """`config` with `within_bin_dims` settled: the dimensions whose position inside the bin reaches the head where
    the head models it (`modelled`), none where it reads the bin alone."""
    if config.within_bin_dims is not None:
        return config
    if not modelled:
        return dataclasses.replace(config, within_bin_dims=())
    if shown.smooth_dims is None:
        raise ValueError(
            "within_bin='learned' models the position inside the bins of the smooth dimensions, which only the "
            "demonstrations show: pass them (make_policy(..., demonstrations=demos)) or set within_bin_dims"
        )
    return dataclasses.replace(config, within_bin_dims=shown.smooth_dims)


def within_bin_log_prob(params: torch.Tensor, target: torch.Tensor, min_std: float) -> torch.Tensor:
    """log N(u; mean_k, std_k) of the position u inside the target's bin k; params (B, 2K) (means, log stds, each
    per bin, means relative to the bin's centre), target k + u (B,) -> (B,). Stds are no narrower than `min_std`
    bin widths and no wider than one."""
    index = target.floor().long()
    mean, log_std = _bin_gaussian(params, index, min_std)
    z = (target - index - mean) / log_std.exp()
    return -0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)


def sample_within_bin(params: torch.Tensor, index: torch.Tensor, n: torch.Tensor, min_std: float) -> torch.Tensor:
    """k + u with u ~ N(mean_k, std_k) inside bin k (clipped into it); params (B, 2K), index (B,) int64, N(0, 1)
    noise n (B,) (zeros give the mean) -> (B,) floats."""
    mean, log_std = _bin_gaussian(params, index, min_std)
    return index + torch.addcmul(mean, log_std.exp(), n).clamp_(WITHIN_BIN_MIN, WITHIN_BIN_MAX)


def _bin_gaussian(params: torch.Tensor, index: torch.Tensor, min_std: float) -> tuple[torch.Tensor, torch.Tensor]:
    bins = params.shape[1] // 2
    picked = params.view(len(params), 2, bins).gather(2, index.view(-1, 1, 1).expand(-1, 2, 1)).view(-1, 2)  # (B, 2)
    return picked[:, 0] + 0.5, picked[:, 1].clamp(math.log(min_std), 0.0)


def initialize_within_bin(weight: torch.Tensor, bias: torch.Tensor) -> None:
    """Start a per-bin Gaussian output layer (rows [means; log stds], K each) at the bin's centre with the std of a
    uniform position (1/sqrt(12) bin widths), the observation moving it from there. In place."""
    bins = len(bias) // 2
    weight.mul_(0.1)
    bias[:bins].zero_()
    bias[bins:].fill_(-0.5 * math.log(12.0))


def initialize_mixture(weight: torch.Tensor, bias: torch.Tensor, values: torch.Tensor, min_std: float) -> None:
    """Start one dimension's mixture output layer (rows [logits; means; log stds] of K each) with its component means
    at the demonstrations' quantiles and equal weights, so the components begin spread over the data instead of all
    near 0, where they collapse onto the densest value. In place; `values` are the standardised targets (N,)."""
    k = len(bias) // 3
    quantiles = torch.quantile(values.float(), (torch.arange(k, dtype=torch.float32) + 0.5) / k)
    spread = float(torch.quantile(values.float(), 0.95) - torch.quantile(values.float(), 0.05)) / k
    weight[:k].mul_(0.1)
    weight[k : 2 * k].mul_(0.1)  # the observation moves the means from there as training needs
    bias[:k].zero_()
    bias[k : 2 * k].copy_(quantiles.to(bias))
    bias[2 * k :].fill_(math.log(max(spread, min_std)))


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

    def __init__(self, input_dim: int, spec: ActionSpec, hidden_sizes: tuple[int, ...], config: MixtureConfig):
        super().__init__()
        self.spec = spec
        self.sizes = [param_size(d, config.num_components) for d in spec.dims]
        self.config = config
        self.net = mlp([input_dim, *hidden_sizes, sum(self.sizes)])
        self.within: nn.Linear | None = None
        if config.within_bin_dims:
            self._build_within()

    def _build_within(self) -> None:
        """The per-bin Gaussians of `config.within_bin_dims`, read off the MLP's last hidden layer."""
        last = self.net[-1]
        outputs = sum(2 * self.spec.dims[i].size for i in self.config.within_bin_dims)
        self.within = nn.Linear(last.in_features, outputs, device=last.weight.device)
        initialize_within_bin(self.within.weight.data, self.within.bias.data)

    def params(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net(x).split(self.sizes, dim=-1)

    def _params_and_within(self, x: torch.Tensor) -> tuple[tuple[torch.Tensor, ...], dict[int, torch.Tensor]]:
        """Every dimension's parameters and, per within-bin dimension, its per-bin Gaussians (B, 2K)."""
        if self.within is None:
            return self.params(x), {}
        hidden = self.net[:-1](x)
        sizes = [2 * self.spec.dims[i].size for i in self.config.within_bin_dims]
        within = dict(zip(self.config.within_bin_dims, self.within(hidden).split(sizes, dim=-1)))
        return self.net[-1](hidden).split(self.sizes, dim=-1), within

    def log_prob(self, x: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        params, within = self._params_and_within(x)
        min_std = self.config.min_std
        return sum(
            dim_log_prob(d, p, actions[:, i], min_std)
            + (within_bin_log_prob(within[i], actions[:, i], min_std) if i in within else 0.0)
            for i, (d, p) in enumerate(zip(self.spec.dims, params))
        )

    def mixture_parameters(self, x: torch.Tensor, actions: torch.Tensor | None = None) -> dict[int, torch.Tensor]:
        """Each continuous dimension's mixture at `x`; `actions` are not needed, no dimension depends on another."""
        return {i: p for i, (d, p) in enumerate(zip(self.spec.dims, self.params(x))) if d.kind == "continuous"}

    def initialize_from_data(self, actions: torch.Tensor) -> None:
        last = self.net[-1]
        start = 0
        for i, (dim, size) in enumerate(zip(self.spec.dims, self.sizes)):
            if dim.kind == "continuous":
                rows = slice(start, start + size)
                initialize_mixture(last.weight.data[rows], last.bias.data[rows], actions[:, i], self.config.min_std)
            start += size

    def sample(self, x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        dims = self.spec.dims
        params, within = self._params_and_within(x)
        gumbels, normals = draw_noise(dims, self.config.num_components, len(x), generator, x.device)
        normals = iter(n.mul_(0.0) if self.config.low_noise else n for n in normals)
        values = [
            sample_with_noise(d, p, g, None if d.kind == "categorical" else next(normals), self.config)
            for d, p, g in zip(dims, params, gumbels)
        ]
        if within:
            inside = normal((len(x), len(within)), generator, x.device).mul_(0.0 if self.config.low_noise else 1.0)
            for column, (i, p) in enumerate(within.items()):
                values[i] = sample_within_bin(p, values[i], inside[:, column], self.config.min_std)
        return torch.stack(values, dim=1).float()  # (B, D); stack promotes int64 indices next to mixture values

"""p(a|o) = prod_i p(a_i | a_<i, o), PixelCNN-style (the paper's Eq. 4).

Each dimension k has its own MLP whose first layer reads the features and the encoding (one-hot or value) of the
dimensions generated before it. That first layer is one masked, MADE-style matrix (Germain et al. 2015) over
[features, action encoding]: the block from dimension j's encoding to dimension k's units is zero unless j < k. The
D per-dimension MLPs' later layers are stacked into (D, in, out) tensors, so teacher forcing is one batched matmul
per layer, and a sampling step is `addmm` on a (in, out) slice, the fastest layout at batch 1.

Training feeds the expert's earlier dimensions (teacher forcing), so every dimension's loss comes from one pass.
Sampling goes one dimension after another, with as few ops as the sequence allows: the features' projection for
every dimension is one matmul, all noise is one draw, and once dimension j is sampled its encoding's contribution to
every later dimension is added with one row look-up (one-hot times a matrix is a row), so dimension k costs its own
MLP and about three ops more. The per-dimension views of the weights that sampling reads are made once and kept
while the parameters keep their storage (`_sampling_plan`). What remains at batch 1 is mostly the D matrix-vector
products themselves, which read D times the weights of the independent head's one MLP.

A binned smooth dimension's position inside its bin (`stochact.model.heads.distributions`, per-bin Gaussians) is
read off the same dimension's last hidden layer by a stacked layer of its own; later dimensions see the bin.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from stochact.model.heads.base import BinsShown, Head
from stochact.model.heads.distributions import (
    dim_log_prob,
    draw_noise,
    encode_actions,
    initialize_mixture,
    initialize_within_bin,
    normal,
    param_size,
    sample_with_noise,
    sample_within_bin,
    settle_within_bin,
    within_bin_log_prob,
)
from stochact.model.heads.independent import IndependentConfig
from stochact.model.spaces import ActionDim, ActionSpec


class SamplingStep(NamedTuple):
    """What sampling one dimension reads, as views of the head's parameters."""

    dim: ActionDim
    hidden: tuple[tuple[torch.Tensor, torch.Tensor], ...]
    """Its hidden layers after the first, each (weight (in, out), bias (out,)), each followed by a ReLU."""
    output: tuple[torch.Tensor, torch.Tensor]
    """Its output layer, (weight (hidden, padded), bias (padded,))."""
    size: int | None
    """The columns of the output layer it uses, or None when that is every column (no padding to drop)."""
    rows: torch.Tensor | None
    """The rows of layer 1 its encoding feeds, (width, D * hidden); None for the last dimension, which feeds none."""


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
    takes_bins = True
    smooth_as_values = True

    def __init__(self, feature_dim: int, spec: ActionSpec, config: AutoregressiveConfig):
        super().__init__(feature_dim, spec, config)
        order = config.order if config.order is not None else tuple(range(len(spec)))
        if sorted(order) != list(range(len(spec))):
            raise ValueError(f"order must be a permutation of 0..{len(spec) - 1}, got {order}")
        self.order = order
        self.dims = [spec.dims[i] for i in order]
        self.widths = [d.size if d.kind == "categorical" else 1 for d in self.dims]  # encoding width per dimension
        self.offsets = [feature_dim + sum(self.widths[:k]) for k in range(len(self.dims))]  # first row of each
        self.sizes = [param_size(d, config.num_components) for d in self.dims]
        self.feature_dim, self.hidden = feature_dim, config.hidden_sizes[0]
        num_dims, width, hidden = len(self.dims), sum(self.widths), config.hidden_sizes[0]

        # Layer 1, rows [features; encoding of every dimension], columns D blocks of `hidden` units, masked.
        mask = torch.zeros(feature_dim + width, num_dims, hidden)
        self.first_weight = nn.Parameter(torch.zeros(feature_dim + width, num_dims * hidden))
        self.first_bias = nn.Parameter(torch.zeros(num_dims * hidden))
        for k in range(num_dims):
            fan_in = self.offsets[k]  # the features and dimensions 0..k-1
            mask[:fan_in, k] = 1.0
            block = slice(k * hidden, (k + 1) * hidden)
            _linear_init(self.first_weight.data[:fan_in, block], self.first_bias.data[block], fan_in)
        self.register_buffer("mask", mask.view(feature_dim + width, num_dims * hidden), persistent=False)

        # Layers 2.. of the D MLPs, stacked; the output layer is padded to the widest dimension's parameter count
        # (padding columns are never read, so they get no gradient).
        sizes = [*config.hidden_sizes, max(self.sizes)]
        self.weights = nn.ParameterList([nn.Parameter(torch.empty(num_dims, i, o)) for i, o in zip(sizes, sizes[1:])])
        self.biases = nn.ParameterList([nn.Parameter(torch.empty(num_dims, o)) for o in sizes[1:]])
        for weight, bias in zip(self.weights, self.biases):
            for k in range(num_dims):
                _linear_init(weight.data[k], bias.data[k], weight.shape[1])

        self.within_steps: list[int] = []  # generation steps of the dimensions whose position inside the bin is modelled
        self.within_weight: nn.Parameter | None = None  # (S, hidden, 2K), one per within-bin step
        self.within_bias: nn.Parameter | None = None  # (S, 2K)
        if config.within_bin_dims:
            self._build_within()

        identity = list(order) == sorted(order)
        inverse = torch.tensor([order.index(i) for i in range(num_dims)])
        self.register_buffer("inverse_order", None if identity else inverse, persistent=False)
        self._plan: tuple[tuple[int, ...], tuple[torch.Tensor, torch.Tensor, list[SamplingStep]]] | None = None

    def _build_within(self) -> None:
        """The per-bin Gaussians of `config.within_bin_dims`, each read off its dimension's last hidden layer."""
        self.within_steps = [k for k, i in enumerate(self.order) if i in self.config.within_bin_dims]
        last = self.weights[-1]
        bins = self.dims[self.within_steps[0]].size  # every binned dimension has `num_bins` bins
        self.within_weight = nn.Parameter(torch.empty(len(self.within_steps), last.shape[1], 2 * bins, device=last.device))
        self.within_bias = nn.Parameter(torch.empty(len(self.within_steps), 2 * bins, device=last.device))
        for s in range(len(self.within_steps)):
            _linear_init(self.within_weight.data[s], self.within_bias.data[s], last.shape[1])
            initialize_within_bin(self.within_weight.data[s].T, self.within_bias.data[s])

    def _teacher_forced(self, features: torch.Tensor, ordered: torch.Tensor) -> list[torch.Tensor]:
        """Every dimension's distribution parameters given the earlier ones of `ordered` (generation order)."""
        return self._teacher_forced_with_hidden(features, ordered)[0]

    def _teacher_forced_with_hidden(self, features: torch.Tensor, ordered: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """`_teacher_forced`'s parameters and every dimension's last hidden layer (D, B, hidden)."""
        # Teacher forcing: every dimension's first layer from the features and the expert's earlier dimensions.
        inputs = torch.cat([features, encode_actions(self.dims, ordered)], dim=1)  # (B, F + E)
        pre = torch.addmm(self.first_bias, inputs, self.first_weight * self.mask)  # (B, D * hidden)
        h = F.relu(pre.view(len(pre), len(self.dims), self.hidden)).transpose(0, 1)  # (D, B, hidden)
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases)):
            hidden = h  # after the loop: the output layer's input
            h = torch.baddbmm(bias.unsqueeze(1), h, weight)  # (D, B, out)
            if i < len(self.weights) - 1:
                h = F.relu(h)
        return [h[k, :, : self.sizes[k]] for k in range(len(self.dims))], hidden

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        ordered = actions[:, list(self.order)]
        params, hidden = self._teacher_forced_with_hidden(features, ordered)
        min_std = self.config.min_std
        total = sum(dim_log_prob(d, p, ordered[:, k], min_std) for k, (d, p) in enumerate(zip(self.dims, params)))
        for s, k in enumerate(self.within_steps):
            within = torch.addmm(self.within_bias[s], hidden[k], self.within_weight[s])  # (B, 2K)
            total = total + within_bin_log_prob(within, ordered[:, k], min_std)
        return total

    def mixture_parameters(self, features, actions, generator=None):
        params = self._teacher_forced(features, actions[:, list(self.order)])
        return {self.order[k]: p for k, (d, p) in enumerate(zip(self.dims, params)) if d.kind == "continuous"}

    @classmethod
    def settle(cls, config: AutoregressiveConfig, spec: ActionSpec, shown: BinsShown) -> AutoregressiveConfig:
        return settle_within_bin(config, shown, modelled=True)

    def initialize_from_data(self, actions: torch.Tensor) -> None:
        weight, bias = self.weights[-1].data, self.biases[-1].data  # (D, in, out), (D, out)
        for k, (i, dim) in enumerate(zip(self.order, self.dims)):
            if dim.kind == "continuous":
                rows = slice(0, self.sizes[k])
                initialize_mixture(weight[k].T[rows], bias[k, rows], actions[:, i], self.config.min_std)

    def loss(self, features, actions, progress):
        nll = -self.log_prob(features, actions).mean()
        return nll, {"nll": nll.item()}

    def _sampling_plan(self) -> tuple[torch.Tensor, torch.Tensor, list[SamplingStep]]:
        """Layer 1's feature rows (F, D * hidden), its bias and every dimension's `SamplingStep`, all views of the
        parameters without autograd history (sampling updates its activations in place, so it cannot carry
        gradients anyway). Made once and reused while the parameters keep their storage: an optimiser step or
        `load_state_dict` writes in place, which the views see; `.to()`, a dtype change or loading with `assign=True`
        gives new storage, and the plan is made again."""
        key = self._storage_key()
        if self._plan is None or self._plan[0] != key:
            with torch.inference_mode(False), torch.no_grad():  # plain views, usable outside inference mode too
                self._plan = key, self._make_plan()
        return self._plan[1]

    def _storage_key(self) -> tuple[int, ...]:
        """Where every parameter's data lives. Read from the modules' parameter dicts: iterating a ParameterList
        looks each entry up by name, four times the cost at batch 1, where this runs on every call."""
        modules = (self, self.weights, self.biases)
        return tuple(p.data_ptr() for module in modules for p in module._parameters.values() if p is not None)

    def _make_plan(self) -> tuple[torch.Tensor, torch.Tensor, list[SamplingStep]]:
        first, padded, last = self.first_weight, self.weights[-1].shape[2], len(self.dims) - 1
        per_dim = zip(*[zip(w.unbind(0), b.unbind(0)) for w, b in zip(self.weights, self.biases)])  # D x layers
        steps = []
        for k, (dim, layers, size) in enumerate(zip(self.dims, per_dim, self.sizes)):
            rows = first[self.offsets[k] : self.offsets[k] + self.widths[k]] if k < last else None
            steps.append(SamplingStep(dim, layers[:-1], layers[-1], size if size < padded else None, rows))
        return first[: self.feature_dim], self.first_bias.detach(), steps

    def sample(self, features, generator=None):
        batch, cfg = len(features), self.config
        feature_rows, first_bias, steps = self._sampling_plan()
        gumbels, normals = draw_noise(self.dims, cfg.num_components, batch, generator, features.device)
        normals = iter(n.mul_(0.0) if cfg.low_noise else n for n in normals)
        if self.within_steps:
            inside = normal((batch, len(self.within_steps)), generator, features.device).mul_(0.0 if cfg.low_noise else 1.0)
        # Mask-free: the unmasked entries of a row only reach the blocks of dimensions already sampled.
        pre = torch.addmm(first_bias, features, feature_rows)  # (B, D * hidden), updated in place
        blocks = pre.view(batch, len(steps), self.hidden).unbind(1)  # D x (B, hidden), views into `pre`
        values = []
        for k, step in enumerate(steps):
            h = blocks[k].relu()
            for weight, bias in step.hidden:
                h = torch.addmm(bias, h, weight).relu_()
            last_hidden = h
            h = torch.addmm(step.output[1], h, step.output[0])
            if step.size is not None:
                h = h[:, : step.size]  # drop the output layer's padding
            categorical = step.dim.kind == "categorical"
            value = sample_with_noise(step.dim, h, gumbels[k], None if categorical else next(normals), cfg)
            if k in self.within_steps:
                s = self.within_steps.index(k)
                within = torch.addmm(self.within_bias[s], last_hidden, self.within_weight[s])  # (B, 2K)
                values.append(sample_within_bin(within, value, inside[:, s], cfg.min_std))
            else:
                values.append(value)
            if step.rows is not None:  # add the sampled dimension's encoding @ its rows to later dimensions' layer 1
                if categorical:
                    pre.add_(step.rows.index_select(0, value))  # one-hot @ rows = one row, (B, D * hidden)
                else:
                    pre.addmm_(value.unsqueeze(1), step.rows)  # (B, 1) @ (1, D * hidden)
        out = torch.stack(values, dim=1).float()  # (B, D) in generation order
        return out if self.inverse_order is None else out.index_select(1, self.inverse_order)


def _linear_init(weight: torch.Tensor, bias: torch.Tensor, fan_in: int) -> None:
    """nn.Linear's default initialisation, U(-1/sqrt(fan_in), 1/sqrt(fan_in)), in place."""
    bound = fan_in**-0.5
    nn.init.uniform_(weight, -bound, bound)
    nn.init.uniform_(bias, -bound, bound)

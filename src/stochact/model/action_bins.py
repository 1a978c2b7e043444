"""How continuous action dimensions reach a head: as values, or as bins (the tokenisation of RT-1, RT-2, OpenVLA).

Demonstrations from keyboards, buttons and scripted controllers put a continuous dimension on a few values (0,
+-0.3, +-1). A Gaussian mixture per dimension handles those badly: its components collapse onto the atoms. Binning
turns such a dimension into a categorical one with one bin per value, so every likelihood head models it exactly
with the machinery it already has for categorical dimensions. A smooth dimension (more distinct values than bins,
a proportional controller's) is the other way round: each bin is a class of its own, the cross-entropy gives no
credit for a neighbouring bin, and the categorical's draws blur around the mode, while a mixture over the value is
pulled towards the value itself. So by default (`continuous="auto"`) only the few-valued dimensions are binned for
the independent and autoregressive heads (docs/results/smooth_actions.md). Binned anyway, a smooth dimension loses
its value inside the bin to the bin's median; with `within_bin="learned"` its head-layout coordinate is the bin
index plus the value's position inside the bin, k + u with u in [0, 1), and the likelihood heads model u with a
Gaussian per bin trained jointly with the bin's logit (Behavior Transformers' residuals). Heads read the bin as the
coordinate's integer part, so a head that ignores u sees plain bins. An optional offset dimension (`bin_offsets`)
keeps the residual as a continuous dimension generated right after its bin instead.

`ActionBins` sits between the action space's model layout (`stochact.model.spaces.ActionSpec`) and the head: it owns the
bin edges (fitted to the demonstrations, stored as buffers, so checkpoints carry them) and gives the head its own
`ActionSpec`, in which each binned dimension is a `Discrete(num_bins)` (followed by its offset when enabled).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from stochact.model.spaces import ActionSpec


@dataclass
class ActionConfig:
    """How the policy presents continuous action dimensions to its head."""

    continuous: Literal["auto", "bins", "values"] = "auto"
    """"bins": a categorical over `num_bins` bins per continuous dimension (those of `binned_dims`); "values": the
    value itself, which the likelihood heads model with a Gaussian mixture (the paper's GMM baseline); "auto", for
    the independent and autoregressive heads: exact bins for the dimensions the demonstrations put on at most
    `num_bins` values (keyboards, buttons), values for the smooth ones (a proportional controller's), and bins
    throughout when no demonstrations are given or an option shapes the smooth dimensions' bins (`bin_edges=
    "uniform"`, `bin_offsets`, `within_bin="learned"`); bins for the variational and joint heads; values for the
    others (deterministic regression, GANs, diffusion, flow). Measured on third-party smooth experts and random
    joints: docs/results/smooth_actions.md and docs/results/README.md, "Continuous actions and bins"."""
    binned_dims: tuple[int, ...] | None = None
    """Under "bins", the continuous dimensions (action-space order) that are binned; the others reach the head as
    values. None: every continuous dimension. Settled by "auto" from the demonstrations."""
    num_bins: int = 32
    """Bins per continuous dimension. A dimension with at most this many distinct values in the demonstrations gets
    one bin per value, and decodes to exactly those values."""
    bin_edges: Literal["quantile", "uniform"] = "quantile"
    """"quantile": equal-mass bins from the demonstrations (fine where the data is dense); "uniform": equal-width bins
    over the action space's bounds (RT-1), or over the data's range for a dimension with an infinite bound."""
    bin_offsets: bool = False
    """Also model the value's offset from its bin's representative (in bin widths) as a continuous dimension, so
    decoded actions are not quantised."""
    within_bin: Literal["median", "learned"] = "median"
    """Where inside its bin a smooth dimension's value lies (a dimension with more distinct values than `num_bins`;
    exact dimensions are unaffected): "median": the bin's median, plain tokenisation; "learned": the position inside
    the bin reaches the head, and heads that model it (autoregressive, independent) learn a Gaussian per bin for it.
    Setting it bins the smooth dimensions under continuous="auto" too. On Meta-World's smooth experts it did not
    beat the medians, and values beat both (docs/results/smooth_actions.md)."""

    def __post_init__(self) -> None:
        if self.continuous not in ("auto", "bins", "values"):
            raise ValueError(f"continuous must be 'auto', 'bins' or 'values', got {self.continuous!r}")
        if self.bin_edges not in ("quantile", "uniform"):
            raise ValueError(f"bin_edges must be 'quantile' or 'uniform', got {self.bin_edges!r}")
        if not 2 <= self.num_bins <= 1024:
            raise ValueError(f"num_bins must be in [2, 1024], got {self.num_bins}")
        if self.within_bin not in ("median", "learned"):
            raise ValueError(f"within_bin must be 'median' or 'learned', got {self.within_bin!r}")
        if self.binned_dims is not None:
            self.binned_dims = tuple(int(i) for i in self.binned_dims)
            if len(set(self.binned_dims)) != len(self.binned_dims) or any(i < 0 for i in self.binned_dims):
                raise ValueError(f"binned_dims must be distinct action dimensions >= 0, got {list(self.binned_dims)}")
        if self.within_bin == "learned" and self.bin_offsets:
            raise ValueError("within_bin='learned' and bin_offsets=True both model the value inside a bin: choose one")


class ActionBins(nn.Module):
    """Model-layout actions (B, D) <-> the head's layout (B, D'), continuous dimensions binned where configured.

    Bin k of a binned dimension spans [edges[k], edges[k + 1]] and decodes to `values[k]`, the median of the
    demonstrations that fell in it; a coordinate k + u with u in (0, 1) (a smooth dimension under
    `within_bin="learned"`) decodes to edges[k] + u (edges[k + 1] - edges[k]). Until fitted, edges are uniform over
    the space's bounds.
    """

    def __init__(self, spec: ActionSpec, config: ActionConfig, use_bins: bool):
        super().__init__()
        self.spec = spec
        self.config = config
        self.continuous_dims = [i for i, d in enumerate(spec.dims) if d.kind == "continuous"]
        chosen = self.continuous_dims if config.binned_dims is None else list(config.binned_dims)
        if not set(chosen) <= set(self.continuous_dims):
            raise ValueError(f"binned_dims {list(config.binned_dims)} name dimensions that are not continuous; "
                             f"the continuous ones are {self.continuous_dims}")
        self.binned = sorted(chosen) if use_bins else []
        self.num_bins = config.num_bins
        parts: list[spaces.Space] = []
        self.head_index: list[int] = []  # the head-layout column of each model-layout dimension
        for i, dim in enumerate(spec.dims):
            self.head_index.append(len(parts))
            if i in self.binned:
                parts.append(spaces.Discrete(self.num_bins))
                if config.bin_offsets:
                    parts.append(spaces.Box(-np.inf, np.inf, (1,), np.float32))
            else:
                parts.append(dim.space())
        binned_columns = [self.head_index[i] for i in self.binned]
        self.head_spec = spec if not self.binned else ActionSpec(spaces.Tuple(parts), binned_columns)
        edges = np.zeros((len(self.binned), self.num_bins + 1), dtype=np.float32)
        for row, i in enumerate(self.binned):
            low, high = spec.dims[i].low, spec.dims[i].high
            edges[row] = np.linspace(low, high, self.num_bins + 1) if np.isfinite([low, high]).all() else np.nan
        self.register_buffer("edges", torch.as_tensor(edges))
        self.register_buffer("values", torch.as_tensor((edges[:, 1:] + edges[:, :-1]) / 2))
        self.exact: bool | None = None
        """After `fit`: whether every binned dimension got one bin per demonstrated value (keyboard, buttons,
        scripted controllers), so that the head's actions are categories in all but name; None before."""
        self.smooth: list[int] = []
        """After `fit`: the binned dimensions (model layout) whose position inside the bin reaches the head."""
        self.exact_dims: list[int] = []
        """After `fit`: the binned dimensions that got one bin per demonstrated value."""

    @property
    def active(self) -> bool:
        return bool(self.binned)

    def fit(self, actions: torch.Tensor) -> None:
        """Bin edges and representatives from the demonstrations' model-layout actions (N, D)."""
        self.exact = bool(self.binned)
        self.smooth, self.exact_dims = [], []
        for row, i in enumerate(self.binned):
            column = actions[:, i].double().cpu().numpy()
            edges, values, exact = _fit_dimension(column, self.num_bins, self.config.bin_edges, self.spec.dims[i])
            self.exact &= exact
            if exact:
                self.exact_dims.append(i)
            elif self.config.within_bin == "learned":
                self.smooth.append(i)
            self.edges[row] = torch.as_tensor(edges, dtype=self.edges.dtype)
            self.values[row] = torch.as_tensor(values, dtype=self.values.dtype)

    def _check_fitted(self) -> None:
        if self.binned and torch.isnan(self.edges).any():
            row = int(torch.isnan(self.edges).any(dim=1).nonzero()[0])
            raise ValueError(
                f"action dimension {self.binned[row]} has an infinite bound, so its bins need data: "
                "train the policy (or call fit_normalization) on demonstrations first"
            )

    def encode(self, actions: torch.Tensor) -> torch.Tensor:
        """(B, D) model layout -> (B, D') head layout: bin indices (and offsets) for binned dimensions."""
        if not self.binned:
            return actions
        self._check_fitted()
        columns = list(actions.unbind(1))
        for row, i in enumerate(self.binned):
            value = actions[:, i].contiguous()
            inner = self.edges[row, 1:-1].contiguous()
            index = torch.searchsorted(inner, value, side="left").clamp_(0, self.num_bins - 1)
            columns[i] = index.to(actions.dtype)
            if i in self.smooth:
                left, width = self.edges[row, index], self._width(row, index)
                columns[i] = columns[i] + ((value - left) / width).clamp(WITHIN_BIN_MIN, WITHIN_BIN_MAX)
            if self.config.bin_offsets:
                columns[i] = torch.stack([columns[i], (value - self.values[row, index]) / self._width(row, index)], 1)
        return torch.cat([c if c.dim() == 2 else c.unsqueeze(1) for c in columns], dim=1)

    def decode(self, head_actions: torch.Tensor) -> torch.Tensor:
        """(B, D') head layout -> (B, D) model layout: each bin's representative (plus its offset), within the bin."""
        if not self.binned:
            return head_actions
        self._check_fitted()
        columns = [head_actions[:, j] for j in self.head_index]
        for row, i in enumerate(self.binned):
            coordinate = head_actions[:, self.head_index[i]]
            index = coordinate.long().clamp(0, self.num_bins - 1)
            value = self.values[row, index]
            within = coordinate - coordinate.floor()
            if bool((within > 0).any()):  # positions inside smooth bins; whole numbers keep the bin's median
                inside = self.edges[row, index] + within.clamp(0.0, 1.0) * (self.edges[row, index + 1] - self.edges[row, index])
                value = torch.where(within > 0, inside, value)
            if self.config.bin_offsets:
                offset = head_actions[:, self.head_index[i] + 1]
                value = torch.minimum(torch.maximum(value + offset * self._width(row, index), self.edges[row, index]),
                                      self.edges[row, index + 1])
            columns[i] = value
        return torch.stack(columns, dim=1)

    def describe(self) -> str:
        """How each continuous dimension reaches the head, for run logs, e.g. "0: 32 quantile bins + position inside;
        3: exact (2 values)" or "0, 1, 2: values; 3: exact (2 values)"; "values" when nothing is binned."""
        if not self.binned:
            return "values"
        values = [i for i in self.continuous_dims if i not in self.binned]
        parts = [f"{', '.join(map(str, values))}: values"] if values else []
        for row, i in enumerate(self.binned):
            if i in self.exact_dims:
                parts.append(f"{i}: exact ({int(torch.unique(self.values[row]).numel())} values)")
            else:
                inside = " + position inside" if i in self.smooth else ""
                parts.append(f"{i}: {self.num_bins} {self.config.bin_edges} bins{inside}")
        return "; ".join(parts)

    def _width(self, row: int, index: torch.Tensor) -> torch.Tensor:
        return (self.edges[row, index + 1] - self.edges[row, index]).clamp_min(1e-6)


WITHIN_BIN_MIN, WITHIN_BIN_MAX = 1e-4, 1.0 - 1e-4
"""The positions inside a bin that a coordinate k + u carries: strictly inside, so that its integer part is k and
its fraction says "place the value inside the bin" (a whole number decodes to the bin's median)."""


def _fit_dimension(column: np.ndarray, num_bins: int, method: str, dim) -> tuple[np.ndarray, np.ndarray, bool]:
    """(edges (num_bins + 1,), representatives (num_bins,), whether each value has a bin of its own) for one
    dimension's demonstrated values."""
    distinct = np.unique(column)
    if len(distinct) <= num_bins:
        # One bin per value, split at the midpoints; unused bins are empty, at the top (never decoded in practice:
        # they see no training targets).
        edges = np.concatenate([[distinct[0]], (distinct[1:] + distinct[:-1]) / 2, [distinct[-1]]])
        edges = np.concatenate([edges, np.full(num_bins + 1 - len(edges), distinct[-1])])
        values = np.concatenate([distinct, np.full(num_bins - len(distinct), distinct[-1])])
        return edges, values, True
    if method == "uniform" and np.isfinite([dim.low, dim.high]).all():
        edges = np.linspace(dim.low, dim.high, num_bins + 1)
    elif method == "uniform":
        edges = np.linspace(column.min(), column.max(), num_bins + 1)
    else:
        edges = np.quantile(column, np.linspace(0.0, 1.0, num_bins + 1))
    index = np.clip(np.searchsorted(edges[1:-1], column, side="left"), 0, num_bins - 1)
    values = (edges[1:] + edges[:-1]) / 2
    for k in np.unique(index):
        values[k] = np.median(column[index == k])
    return edges, values, False

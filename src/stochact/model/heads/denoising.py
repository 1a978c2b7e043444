"""What the iterative generative heads (`diffusion`, `flow`) share: the diffused action vector, the denoiser MLP with
its time embedding, and the train / sample template they fill in.

Both heads learn to move a N(0, I) draw x, of the encoded action's width, to an action. The encoded action holds a
continuous dimension's (standardised) value as one coordinate, and a categorical dimension of k categories as k
coordinates: +1 at its category, -1 elsewhere (a one-hot scaled to +-1, so its spread matches unit-variance noise).
The final sample decodes a categorical dimension as the argmax over its k coordinates.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from stochact.model.encoders import mlp
from stochact.model.heads.base import Head, HeadConfig
from stochact.model.heads.distributions import encode_actions, encoding_width, normal
from stochact.model.spaces import ActionSpec

Predict = Callable[[int, torch.Tensor], torch.Tensor]
"""The denoiser at the i-th sampling time on the current sample x (B, E) -> its output (B, E)."""


@dataclass
class DenoisingConfig(HeadConfig):
    """Heads that sample by integrating a learned denoiser over a few steps."""

    hidden_sizes: tuple[int, ...] = (256, 256, 256)
    """Hidden layers of the denoiser MLP."""
    sampling_steps: int = 10
    """Network evaluations per sample: fewer is faster, more follows the learned dynamics more closely."""
    time_embedding_size: int = 32
    """Width of the sinusoidal embedding of the noise level (half sines, half cosines)."""
    low_noise_emphasis: float = 1.0
    """Training draws noise levels s in [0, 1] (0: the clean action) from Beta(1, p), density p (1 - s)^(p - 1): 1 is
    uniform (DDPM's and rectified flow's rule); larger spends more updates near the data. Uniform, because the noisy
    levels are where a sample picks its mode: weighting training towards low noise mixed the modes on the arm and
    Fetch tasks, at some cost in fit on smooth continuous joints (docs/results/README.md, "Diffusion and flow")."""
    noise_draws: int = 4
    """Noised copies of each training action per step, each at its own noise level and noise: the denoiser learns
    from K (level, noise) pairs per action for one pass of the encoder, a quarter of the gradient noise at 4 for
    little extra time (the denoiser is a small MLP). Several draws raised success and tightened the fit to random
    continuous joints at the same number of steps (docs/results/README.md, "Diffusion and flow")."""
    lr_scale: float = 3.0
    """The optimiser starts at the training learning rate times this and decays it to 0 on a cosine over training
    (Diffusion Policy's schedule): the regression targets are noisy, so a large early step and a small late one beat
    a constant one (on random continuous joints; docs/results/README.md, "Diffusion and flow")."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.sampling_steps < 1:
            raise ValueError(f"sampling_steps must be >= 1, got {self.sampling_steps}")
        if self.low_noise_emphasis < 1:
            raise ValueError(f"low_noise_emphasis must be >= 1 (1: uniform noise levels), got {self.low_noise_emphasis}")
        if self.noise_draws < 1:
            raise ValueError(f"noise_draws must be >= 1, got {self.noise_draws}")
        if self.lr_scale <= 0:
            raise ValueError(f"lr_scale must be > 0, got {self.lr_scale}")
        if self.time_embedding_size < 4 or self.time_embedding_size % 2:
            raise ValueError(f"time_embedding_size must be an even number >= 4, got {self.time_embedding_size}")


def sinusoidal_embedding(t: torch.Tensor, size: int) -> torch.Tensor:
    """Transformer-style position embedding of times t in [0, 1], (N,) -> (N, size), with angular frequencies from
    1000 down to 0.1 per unit time (the usual t * 1000 convention of diffusion codebases)."""
    half = size // 2
    frequencies = 1000.0 * torch.exp(torch.arange(half, device=t.device) * (-math.log(10_000.0) / (half - 1)))
    angles = t.float().unsqueeze(-1) * frequencies  # (N, half)
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Denoiser(nn.Module):
    """MLP on [features, x, embedding(t)] -> a vector of x's width (the noise, or a velocity)."""

    def __init__(self, feature_dim: int, width: int, config: DenoisingConfig):
        super().__init__()
        self.feature_dim, self.width, self.embedding_size = feature_dim, width, config.time_embedding_size
        self.net = mlp([feature_dim + width + self.embedding_size, *config.hidden_sizes, width])

    def forward(self, features: torch.Tensor, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """features (B, F), x (B, E), t (B,) -> (B, E)."""
        return self.net(torch.cat([features, x, sinusoidal_embedding(t, self.embedding_size)], dim=1))

    def conditioned(self, features: torch.Tensor, times: torch.Tensor) -> Predict:
        """`forward` at fixed features and a fixed sequence of times (S,), for sampling.

        The first layer is linear in [features, x, embedding(t)], so the features' and each time's share of it is
        computed once, and each step only adds x's share: at batch 1 the per-step cost is a handful of ops.
        """
        first, rest = self.net[0], self.net[1:]
        f, e = self.feature_dim, self.width
        condition = F.linear(features, first.weight[:, :f], first.bias)  # (B, H)
        per_time = F.linear(sinusoidal_embedding(times, self.embedding_size), first.weight[:, f + e :])  # (S, H)
        hidden = condition.unsqueeze(0) + per_time.unsqueeze(1)  # (S, B, H)
        x_weight = first.weight[:, f : f + e].t()  # (E, H)
        return lambda i, x: rest(torch.addmm(hidden[i], x, x_weight))


class DenoisingHead(Head):
    """Train the denoiser to regress a target on noised actions; sample by integrating it from N(0, I).

    Subclasses define the noising (`noised`), the sampling times and the integrator (`integrate`).
    """

    config_class = DenoisingConfig

    def __init__(self, feature_dim: int, spec: ActionSpec, config: DenoisingConfig):
        super().__init__(feature_dim, spec, config)
        self.config: DenoisingConfig = config
        self.widths = [d.size if d.kind == "categorical" else 1 for d in spec.dims]
        self.width = encoding_width(spec.dims)
        categorical = torch.tensor([d.kind == "categorical" for d in spec.dims]).repeat_interleave(
            torch.tensor(self.widths), output_size=self.width
        )
        self.register_buffer("categorical_columns", categorical, persistent=False)  # (E,)
        self.register_buffer("sampling_times", self.make_sampling_times(), persistent=False)  # (S,)
        self.denoiser = Denoiser(feature_dim, self.width, config)

    def encode(self, actions: torch.Tensor) -> torch.Tensor:
        """Head-layout actions (B, D) -> the diffused vector (B, E): categorical one-hots scaled to +-1."""
        encoded = encode_actions(self.spec.dims, actions)
        return torch.where(self.categorical_columns, 2 * encoded - 1, encoded)

    def decode(self, x: torch.Tensor) -> torch.Tensor:
        """The diffused vector (B, E) -> head-layout actions (B, D): argmax over each categorical dimension's block."""
        parts = x.split(self.widths, dim=1)
        return torch.stack(
            [p.argmax(1).float() if d.kind == "categorical" else p[:, 0] for d, p in zip(self.spec.dims, parts)], dim=1
        )

    def training_noise_levels(self, batch: int, device: torch.device) -> torch.Tensor:
        """Noise levels s in [0, 1) for a training batch, (B,), from Beta(1, `low_noise_emphasis`) by inversion."""
        u = torch.rand(batch, device=device)
        return 1 - u.pow(1 / self.config.low_noise_emphasis)

    def configure_optimizers(self, encoder_parameters, make_optimizer):
        return {"policy": make_optimizer([*encoder_parameters, *self.parameters()], self.config.lr_scale)}

    def training_step(self, features, actions, optimizers, progress, max_grad_norm=None):
        for group in optimizers["policy"].param_groups:  # the cosine decay of `lr_scale`
            group.setdefault("initial_lr", group["lr"])
            group["lr"] = group["initial_lr"] * 0.5 * (1 + math.cos(math.pi * progress))
        return super().training_step(features, actions, optimizers, progress, max_grad_norm)

    def loss(self, features, actions, progress):
        draws = self.config.noise_draws
        if draws > 1:
            features, actions = features.repeat(draws, 1), actions.repeat(draws, 1)
        noisy, t, target = self.noised(self.encode(actions))
        return F.mse_loss(self.denoiser(features, noisy, t), target), {}

    def sample(self, features, generator=None):
        x = normal((len(features), self.width), generator, features.device)  # (B, E)
        return self.decode(self.integrate(self.denoiser.conditioned(features, self.sampling_times), x, generator))

    @abc.abstractmethod
    def make_sampling_times(self) -> torch.Tensor:
        """The times in [0, 1] at which `integrate` evaluates the denoiser, in order, (S,)."""

    @abc.abstractmethod
    def noised(self, clean: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Training input from clean encoded actions (B, E): (noisy (B, E), times (B,), regression target (B, E)).
        Training noise comes from torch's global RNG, which `train` seeds."""

    @abc.abstractmethod
    def integrate(self, predict: Predict, x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """Carry the N(0, I) draw x (B, E) to an encoded action, calling `predict(i, x)` at each sampling time; a
        stochastic integrator draws its fresh noise from `generator`."""

"""A conditional denoising diffusion head in the style of Diffusion Policy (Chi et al., 2023).

Training is DDPM's (Ho et al., 2020): noise the encoded action to a random level k of `train_timesteps` (uniform
by default, see `low_noise_emphasis`) and regress the noise. The noise levels follow the cosine schedule (Nichol &
Dhariwal, 2021). Sampling is DDIM (Song et al., 2021), with fresh noise at each step by default (`eta`), over
`sampling_steps` levels spaced "trailing" from the noisiest one (Lin et al., 2024), so the
first step starts from pure noise. Each step's estimate of the clean action is clipped to the demonstrations' range,
as Diffusion Policy clips to its [-1, 1] normalisation: with noise prediction, the first steps divide by a signal
scale near 0 and would otherwise throw the estimate far outside the data. The step then continues with the noise
that the clipped estimate implies, not the network's, so that each iterate stays a consistent noisy sample (with
the network's noise, more steps mixed the modes of categorical dimensions). The encoding of categorical dimensions
(+-1 one-hots, decoded by argmax) is `stochact.model.heads.denoising`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from stochact.model.heads.denoising import DenoisingConfig, DenoisingHead, Predict
from stochact.model.heads.distributions import normal
from stochact.model.spaces import ActionSpec

UNFITTED_RANGE = 3.0
"""Until fitted to demonstrations, a continuous coordinate is clipped to +-3 standard deviations."""


@dataclass
class DiffusionConfig(DenoisingConfig):
    sampling_steps: int = 20
    """As `DenoisingConfig.sampling_steps`, 20 by measurement: against 10, 20 DDIM steps about halve the share of
    samples off thin supports on the random continuous joints of `benchmarks/bench_random_joints.py`, keep our tasks'
    success and raise FetchPush's, for twice the network evaluations per sample (docs/results/README.md, "Diffusion
    and flow")."""
    train_timesteps: int = 100
    """Discrete noise levels of DDPM training (Diffusion Policy uses 100); DDIM samples a subset of them."""
    eta: float = 1.0
    """DDIM's stochasticity (Song et al.'s eta): 0 is the deterministic DDIM step, 1 re-draws as much fresh noise at
    each step as DDPM's ancestral sampler. 1 by measurement: on our five tasks it raised success, most on Reach, and
    left Fetch unchanged (docs/results/README.md, "Diffusion and flow")."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.sampling_steps <= self.train_timesteps:
            raise ValueError(f"sampling_steps ({self.sampling_steps}) must not exceed train_timesteps ({self.train_timesteps})")
        if not 0 <= self.eta <= 1:
            raise ValueError(f"eta must be in [0, 1] (0: deterministic DDIM, 1: DDPM-like), got {self.eta}")


def cosine_alphas_cumprod(timesteps: int, offset: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """Signal fraction alpha_bar_k of each noise level k (Nichol & Dhariwal's Eq. 17, betas clipped at 0.999), (T,)."""

    def alpha_bar(s: float) -> float:
        return math.cos((s + offset) / (1 + offset) * math.pi / 2) ** 2

    betas = [min(1 - alpha_bar((k + 1) / timesteps) / alpha_bar(k / timesteps), max_beta) for k in range(timesteps)]
    # On the CPU even where the architecture is built on the meta device (checkpoint checks): the DDIM steps are
    # read back as numbers.
    return torch.cumprod(1 - torch.tensor(betas, dtype=torch.float64, device="cpu"), dim=0).float()


class DiffusionHead(DenoisingHead):
    config_class = DiffusionConfig

    def __init__(self, feature_dim: int, spec: ActionSpec, config: DiffusionConfig):
        super().__init__(feature_dim, spec, config)
        self.config: DiffusionConfig = config
        alphas_cumprod = cosine_alphas_cumprod(config.train_timesteps)
        self.register_buffer("alphas_cumprod", alphas_cumprod, persistent=False)  # (T,)
        levels = self.sampling_levels()
        signal = alphas_cumprod[levels].tolist() + [1.0]  # the last step lands on the clean action
        # (alpha_bar now, alpha_bar next, sigma^2): of the next level's noise, the share sigma^2 is fresh (DDIM's Eq. 16).
        self.ddim_steps = [(a, p, config.eta**2 * (1 - p) / (1 - a) * (1 - a / p)) for a, p in zip(signal[:-1], signal[1:])]
        low = torch.where(self.categorical_columns, -1.0, -UNFITTED_RANGE)
        self.register_buffer("low", low)  # (E,) clip range of the clean-action estimate
        self.register_buffer("high", -low)

    def sampling_levels(self) -> torch.Tensor:
        """DDIM's noise levels, noisiest first: T-1 and then every T/S levels down ("trailing" spacing), (S,)."""
        steps, timesteps = self.config.sampling_steps, self.config.train_timesteps
        return (timesteps - torch.arange(steps, device="cpu") * (timesteps / steps)).round().long() - 1

    def make_sampling_times(self):
        return self.sampling_levels() / self.config.train_timesteps

    def initialize_from_data(self, actions):
        encoded = self.encode(actions)
        self.low.copy_(torch.where(self.categorical_columns, -1.0, encoded.min(dim=0).values))
        self.high.copy_(torch.where(self.categorical_columns, 1.0, encoded.max(dim=0).values))

    def noised(self, clean):
        levels = (self.training_noise_levels(len(clean), clean.device) * self.config.train_timesteps).long()
        signal = self.alphas_cumprod[levels].unsqueeze(1)  # (B, 1)
        noise = torch.randn_like(clean)
        noisy = signal.sqrt() * clean + (1 - signal).sqrt() * noise
        return noisy, levels / self.config.train_timesteps, noise

    def integrate(self, predict: Predict, x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        for i, (signal, next_signal, fresh) in enumerate(self.ddim_steps):
            noise = predict(i, x)
            clean = torch.sub(x, noise, alpha=math.sqrt(1 - signal)).div_(math.sqrt(signal)).clamp_(self.low, self.high)
            noise = torch.sub(x, clean, alpha=math.sqrt(signal)).div_(math.sqrt(1 - signal))  # the noise x implies
            x = torch.add(clean.mul_(math.sqrt(next_signal)), noise, alpha=math.sqrt(1 - next_signal - fresh))
            if fresh > 0:
                x.add_(normal(tuple(x.shape), generator, x.device), alpha=math.sqrt(fresh))
        return x

"""Conditional flow matching with a rectified (straight) path (Lipman et al., 2023; Liu et al., 2023).

x_t = (1 - t) x_0 + t x_1 runs from a N(0, I) draw x_0 at t = 0 to an encoded demonstration x_1 at t = 1; the
denoiser regresses the path's velocity x_1 - x_0 (at times weighted towards t = 1, see `low_noise_emphasis`), and
sampling integrates it with `sampling_steps` evaluations of it (Euler steps, or midpoint steps: `solver`). The
encoding of categorical dimensions (+-1 one-hots, decoded by argmax) is `stochact.model.heads.denoising`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from stochact.model.heads.denoising import DenoisingConfig, DenoisingHead, Predict


@dataclass
class FlowConfig(DenoisingConfig):
    """Flow matching's options are the shared denoising ones, with more noise draws.

    `sampling_steps` stays at 10 Euler steps. Integrating more exactly (20 Euler steps, or the midpoint solver at 10
    evaluations) halves the share of samples off thin supports on random continuous joints, but on the car success
    moved down (docs/results/README.md, "Diffusion and flow"): a user whose actions lie on thin supports should ask
    for `solver="midpoint"`."""

    noise_draws: int = 8
    """As `DenoisingConfig.noise_draws`, 8 by measurement: against 4, flow kept its success on our tasks and Fetch,
    recovered LineFollow and fitted the tests' random continuous joint more closely (docs/results/README.md,
    "Diffusion and flow")."""
    solver: Literal["euler", "midpoint"] = "euler"
    """How the velocity is integrated from t = 0 to 1 with `sampling_steps` network evaluations: "euler" takes that
    many steps; "midpoint" (second-order Runge-Kutta) takes half as many, each evaluating the velocity at its start
    and then at its middle, and needs an even `sampling_steps`. At 10 evaluations it fits random continuous joints
    as closely as 20 Euler steps do, at the cost of 10 (docs/results/README.md, "Continuous actions and bins")."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.solver not in ("euler", "midpoint"):
            raise ValueError(f"solver must be 'euler' or 'midpoint', got {self.solver!r}")
        if self.solver == "midpoint" and self.sampling_steps % 2:
            raise ValueError(
                f"the midpoint solver evaluates the velocity twice a step: sampling_steps must be even, got {self.sampling_steps}"
            )


class FlowHead(DenoisingHead):
    config_class = FlowConfig

    def make_sampling_times(self):
        if self.config.solver == "euler":
            return torch.arange(self.config.sampling_steps) / self.config.sampling_steps
        starts = torch.arange(self.config.sampling_steps // 2) / (self.config.sampling_steps // 2)
        return torch.stack([starts, starts + 0.5 / len(starts)], dim=1).flatten()  # each step's start, then its middle

    def noised(self, clean):
        t = 1 - self.training_noise_levels(len(clean), clean.device)
        noise = torch.randn_like(clean)
        noisy = torch.lerp(noise, clean, t.unsqueeze(1))
        return noisy, t, clean - noise

    def integrate(self, predict: Predict, x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        if self.config.solver == "euler":
            for i in range(self.config.sampling_steps):
                x = x.add(predict(i, x), alpha=1 / self.config.sampling_steps)
            return x
        step = 2 / self.config.sampling_steps
        for k in range(self.config.sampling_steps // 2):
            middle = x.add(predict(2 * k, x), alpha=step / 2)
            x = x.add(predict(2 * k + 1, middle), alpha=step)
        return x

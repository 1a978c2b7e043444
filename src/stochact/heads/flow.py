"""Conditional flow matching with a rectified (straight) path (Lipman et al., 2023; Liu et al., 2023).

x_t = (1 - t) x_0 + t x_1 runs from a N(0, I) draw x_0 at t = 0 to an encoded demonstration x_1 at t = 1; the
denoiser regresses the path's velocity x_1 - x_0 (at times weighted towards t = 1, see `low_noise_emphasis`), and sampling integrates it with `sampling_steps`
Euler steps. The encoding of categorical dimensions (+-1 one-hots, decoded by argmax) is `stochact.heads.denoising`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from stochact.heads.denoising import DenoisingConfig, DenoisingHead, Predict


@dataclass
class FlowConfig(DenoisingConfig):
    """Flow matching's options are the shared denoising ones, with more noise draws.

    `sampling_steps` stays at 10 Euler steps. 20 halve the share of samples off thin supports on random continuous
    joints (1-5% to 0.6-2.4%), but on our tasks and Fetch success moved down within the intervals (FetchPush 56% to
    49%, LineFollow 96% to 95%; README, "Beyond the paper"): a user whose actions lie on thin supports should ask
    for 20."""

    noise_draws: int = 8
    """As `DenoisingConfig.noise_draws`, 8 by measurement: against 4, flow kept its success on our tasks and Fetch
    and recovered LineFollow (93% to 96% of laps), and off-support on the tests' random continuous joint fell from
    3.3% to 2.0% (README, "Beyond the paper")."""


class FlowHead(DenoisingHead):
    config_class = FlowConfig

    def make_sampling_times(self):
        return torch.arange(self.config.sampling_steps) / self.config.sampling_steps

    def noised(self, clean):
        t = 1 - self.training_noise_levels(len(clean), clean.device)
        noise = torch.randn_like(clean)
        noisy = torch.lerp(noise, clean, t.unsqueeze(1))
        return noisy, t, clean - noise

    def integrate(self, predict: Predict, x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        for i in range(self.config.sampling_steps):
            x = x.add(predict(i, x), alpha=1 / self.config.sampling_steps)
        return x

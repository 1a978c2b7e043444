"""Conditional GANs for actions (the paper's Sec. IV-B): generator G(o, z) -> a against a discriminator D(o, a).

Both networks see the observation features (D gets them detached, so the encoder learns only through G).
Categorical dimensions leave G as straight-through Gumbel-softmax one-hots, so D compares one-hots with one-hots
and gradients still reach G. GANs are prone to mode collapse (G emits one mode that fools D); the library does not
hide it: evaluation reports mode entropy and the joint distance to the expert.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from stochact.model.encoders import mlp
from stochact.model.heads.base import Head, HeadConfig, average_and_clip_gradients
from stochact.model.heads.distributions import encode_actions, encoding_width, gumbel, normal
from stochact.model.spaces import ActionSpec


@dataclass
class GanConfig(HeadConfig):
    noise_size: int = 16
    """Dimensions of the generator's N(0, I) input noise z."""
    temperature: float = 1.0
    """Gumbel-softmax temperature of the generator's categorical outputs."""
    critic_steps: int = 1
    """Discriminator updates per generator update."""
    betas: tuple[float, float] = (0.5, 0.999)
    """Adam betas of both optimisers (DCGAN's beta1 = 0.5)."""
    lr_scale: float = 0.5
    """Both optimisers use the training learning rate times this (GANs prefer smaller steps)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.betas = tuple(float(b) for b in self.betas)
        if self.noise_size < 1 or self.critic_steps < 1:
            raise ValueError(f"noise_size and critic_steps must be >= 1, got {self.noise_size}, {self.critic_steps}")
        if self.temperature <= 0 or self.lr_scale <= 0:
            raise ValueError(f"temperature and lr_scale must be > 0, got {self.temperature}, {self.lr_scale}")


@dataclass
class WganConfig(GanConfig):
    critic_steps: int = 5
    """WGAN-GP trains the critic 5 times per generator step (Gulrajani et al., 2017)."""
    betas: tuple[float, float] = (0.5, 0.9)
    gradient_penalty: float = 10.0
    """Weight of the penalty on (||grad_a D|| - 1)^2 at interpolates between real and generated actions."""


class GanHead(Head):
    """Non-saturating conditional GAN."""

    config_class = GanConfig

    def __init__(self, feature_dim: int, spec: ActionSpec, config: GanConfig):
        super().__init__(feature_dim, spec, config)
        self.config: GanConfig = config
        self.widths = [d.size if d.kind == "categorical" else 1 for d in spec.dims]
        width = encoding_width(spec.dims)
        self.generator = mlp([feature_dim + config.noise_size, *config.hidden_sizes, width])
        self.discriminator = mlp([feature_dim + width, *config.hidden_sizes, 1])

    def _generate(self, features: torch.Tensor, generator: torch.Generator | None = None, train: bool = False) -> torch.Tensor:
        """Generated actions in the encoded layout (one-hots / values), (B, E)."""
        z = normal((len(features), self.config.noise_size), generator, features.device)
        outputs = self.generator(torch.cat([features, z], dim=1)).split(self.widths, dim=-1)
        parts = []
        for dim, out in zip(self.spec.dims, outputs):
            if dim.kind != "categorical":
                parts.append(out)
            elif train:
                parts.append(F.gumbel_softmax(out, tau=self.config.temperature, hard=True))
            else:
                noisy = out + self.config.temperature * gumbel(tuple(out.shape), generator, out.device)
                parts.append(F.one_hot(noisy.argmax(-1), dim.size).float())
        return torch.cat(parts, dim=1)

    def _critic(self, features: torch.Tensor, encoded: torch.Tensor) -> torch.Tensor:
        return self.discriminator(torch.cat([features, encoded], dim=1)).squeeze(-1)

    def sample(self, features, generator=None):
        parts = self._generate(features, generator).split(self.widths, dim=-1)
        return torch.stack(
            [p.argmax(-1).float() if d.kind == "categorical" else p[:, 0] for d, p in zip(self.spec.dims, parts)], dim=1
        )

    def validation_loss(self, features, actions):
        return None

    def configure_optimizers(self, encoder_parameters, make_optimizer):
        """The encoder learns through the generator's loss only; the critic has an optimiser of its own."""
        cfg = self.config
        return {
            "generator": make_optimizer([*encoder_parameters, *self.generator.parameters()], cfg.lr_scale, betas=cfg.betas),
            "discriminator": make_optimizer(list(self.discriminator.parameters()), cfg.lr_scale, betas=cfg.betas),
        }

    def discriminator_loss(self, features: torch.Tensor, real: torch.Tensor, fake: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        real_logit, fake_logit = self._critic(features, real), self._critic(features, fake)
        loss = F.binary_cross_entropy_with_logits(real_logit, torch.ones_like(real_logit)) + F.binary_cross_entropy_with_logits(
            fake_logit, torch.zeros_like(fake_logit)
        )
        metrics = {"d_real": torch.sigmoid(real_logit).mean().item(), "d_fake": torch.sigmoid(fake_logit).mean().item()}
        return loss, metrics

    def generator_loss(self, features: torch.Tensor, fake: torch.Tensor) -> torch.Tensor:
        logit = self._critic(features, fake)
        return F.binary_cross_entropy_with_logits(logit, torch.ones_like(logit))

    def training_step(self, features, actions, optimizers, progress, max_grad_norm=None):
        frozen = features.detach()
        real = encode_actions(self.spec.dims, actions)
        for _ in range(self.config.critic_steps):
            fake = self._generate(frozen, train=True).detach()
            d_loss, metrics = self.discriminator_loss(frozen, real, fake)
            optimizers["discriminator"].zero_grad(set_to_none=True)
            d_loss.backward()
            average_and_clip_gradients(optimizers["discriminator"], max_grad_norm)
            optimizers["discriminator"].step()
        g_loss = self.generator_loss(frozen, self._generate(features, train=True))
        optimizers["generator"].zero_grad(set_to_none=True)
        g_loss.backward()
        average_and_clip_gradients(optimizers["generator"], max_grad_norm)
        optimizers["generator"].step()
        # The discriminator's gradients from the generator step are discarded by its next zero_grad.
        return {"loss": g_loss.item(), "d_loss": d_loss.item(), "g_loss": g_loss.item(), **metrics}


class WganHead(GanHead):
    """WGAN-GP: a Wasserstein critic with a gradient penalty in place of the classifier."""

    config_class = WganConfig

    def discriminator_loss(self, features, real, fake):
        real_score, fake_score = self._critic(features, real), self._critic(features, fake)
        mix = torch.rand(len(real), 1, device=real.device)
        interpolates = (mix * real + (1 - mix) * fake).requires_grad_(True)
        (grad,) = torch.autograd.grad(self._critic(features, interpolates).sum(), interpolates, create_graph=True)
        penalty = ((grad.norm(dim=1) - 1) ** 2).mean()
        distance = real_score.mean() - fake_score.mean()
        loss = -distance + self.config.gradient_penalty * penalty
        return loss, {"wasserstein": distance.item(), "gradient_penalty": penalty.item()}

    def generator_loss(self, features, fake):
        return -self._critic(features, fake).mean()

"""Variational action prediction: a latent z explains the choice the observation does not (the paper's Sec. IV-C).

    prior      p(z | o)     a small network over a categorical z (or a Gaussian z); optionally the paper's fixed
                            uniform p(z)
    posterior  q(z | o, a)  an MLP on [features, action]
    decoder    p(a | o, z)  factorised over dimensions: within one z the dimensions are independent, and z carries
                            the correlation between them (which mode the expert chose); or autoregressive over them
                            (`decoder="autoregressive"`), for modes whose shape within one z is itself a dependence,
                            such as a diagonal line of continuous actions

For a categorical latent, training maximises the exact marginal likelihood, summed over its `latent_size` values (the
decoder runs once per value), tempered over the first part of training (deterministic annealing, as for mixture
models fitted by EM) so that no value is starved before the values have split between the modes, and fits q to the
exact posterior; the paper's beta-weighted ELBO,
E_q[log p(a|o,z)] - beta * KL(q(z|o,a) || p(z|o)), with a straight-through Gumbel-softmax whose temperature is
annealed, is one option away (`estimator="gumbel"`). The Gaussian latent trains on that ELBO with the
reparameterisation trick. At test time z is drawn from the prior, never fixed at its mean, so every mode keeps
its share.

Defaults differ from the paper's set-up where our measurements on the synthetic problems (docs/results/README.md,
"The variational head's defaults") showed it failing: with a fixed uniform prior and beta = 1, training within a few thousand steps fell into
posterior collapse (z ignored, the head becomes the independent one), and when it did not, mode shares were skewed
because each mode gets a whole number of the latent_size categories.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn
from torch.nn import functional as F

from stochact.model.encoders import mlp
from stochact.model.heads.autoregressive import AutoregressiveConfig, AutoregressiveHead
from stochact.model.heads.base import BinsShown, Head
from stochact.model.heads.distributions import (
    Factorized,
    encode_actions,
    encoding_width,
    gumbel,
    normal,
    nucleus,
    settle_within_bin,
)
from stochact.model.heads.independent import IndependentConfig
from stochact.model.spaces import ActionSpec


LATENT_EMBEDDING = 32
"""Width of the categorical latent's embedding at the decoder's input."""


@dataclass
class VariationalConfig(IndependentConfig):
    latent: Literal["auto", "categorical", "gaussian"] = "auto"
    """Latent family. "auto": categorical (the paper's choice) unless every dimension is continuous (a Box modelled as
    values), where it is Gaussian: a categorical z cut a continuous family of actions into too few pieces for the
    factorised decoder to learn from. Binned actions (with or without `bin_offsets`) keep the categorical z."""
    latent_size: int = 8
    """Categories of the categorical latent (at least the number of modes), or dimensions of the Gaussian one."""
    estimator: Literal["exact", "gumbel"] = "exact"
    """Training objective for a categorical latent. "exact": the marginal likelihood log sum_z p(z|o) p(a|o,z), which
    is the ELBO at its optimum q = p(z|o,a); q is fitted to that exact posterior, and beta and the warm-up do not
    apply. "gumbel": the paper's beta-ELBO with a one-sample straight-through Gumbel-softmax. On random joints the
    Gumbel estimate (and the exactly summed ELBO with a learned q) left z encoding too little, emitting combinations
    off the support (docs/results/README.md, "The variational head's defaults")."""
    annealing: float = 0.3
    """Fraction of training over which the exact estimator's likelihood is tempered (deterministic annealing): the
    loss is -(1/t) log sum_z (p(z|o) p(a|o,z))^t with t rising geometrically from `annealing_start` to 1, so that
    early on every latent value learns from every sample and values split between modes before any is starved.
    Without it, latent values left unused made the head miss random joints it otherwise fits (docs/results/README.md,
    "The variational head's defaults"); 0 turns it off."""
    annealing_start: float = 0.3
    """Temperature exponent t at the start of annealing."""
    decoder: Literal["auto", "factorized", "autoregressive"] = "auto"
    """p(a | o, z). "factorized" (the paper's): independent dimensions given z, so each latent value's share of the
    actions is a box, and a thin diagonal mode needs many values to be covered without spilling off it.
    "autoregressive": p(a_i | a_<i, o, z) (the autoregressive head's network with z at its input), which can follow
    such a mode within one value. "auto": factorized for categorical actions, and for continuous ones whose binned
    demonstrations took one value per bin (keyboard-like: the bins are categories in all but name;
    settled from the demonstrations before the head is built, and saved as the choice made; without demonstrations
    such bins get the autoregressive decoder); autoregressive for smooth continuous actions, binned or not. On random
    continuous joints the factorized decoder spills off thin supports; on keyboard-valued actions it trains faster
    than the autoregressive one at the same success (docs/results/README.md, "The variational head's defaults" and
    "Continuous actions and bins")."""
    prior: Literal["learned", "uniform"] = "learned"
    """p(z | o) from a network (a conditional VAE, Sohn et al. 2015), or the paper's fixed uniform / N(0, I) p(z)."""
    beta: float = 0.1
    """KL weight; 1 is the true ELBO. The paper notes results are sensitive to it. A learned prior still fits the
    posterior under a small weight (Adam rescales its gradients), so 0.1 keeps z informative at little cost."""
    kl_warmup: float = 0.3
    """Fraction of training over which the KL weight ramps from 0 to beta, so the posterior becomes informative
    before the KL pulls it towards the prior."""
    temperature_start: float = 1.0
    """Gumbel-softmax temperature at the start of training."""
    temperature_end: float = 0.5
    """Temperature at the end; annealed geometrically with training progress."""
    latent_resample: Literal["step", "episode"] = "step"
    """When a rollout (`Policy.actor`) draws z. "step": afresh with every action, so the action's choice is remade
    each step. "episode": once per episode, from p(z | o) at its first observation, and kept until the episode
    ends, so that a choice the observation never shows again (a demonstrator's speed for the whole run) is kept.
    Training and the stateless `sample` are the same either way."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.prior not in ("learned", "uniform"):
            raise ValueError(f"prior must be 'learned' or 'uniform', got {self.prior!r}")
        if self.latent not in ("auto", "categorical", "gaussian"):
            raise ValueError(f"latent must be 'auto', 'categorical' or 'gaussian', got {self.latent!r}")
        if self.decoder not in ("auto", "factorized", "autoregressive"):
            raise ValueError(f"decoder must be 'auto', 'factorized' or 'autoregressive', got {self.decoder!r}")
        if self.estimator not in ("exact", "gumbel"):
            raise ValueError(f"estimator must be 'exact' or 'gumbel', got {self.estimator!r}")
        if self.latent_size < 1:
            raise ValueError(f"latent_size must be >= 1, got {self.latent_size}")
        if not 0 <= self.annealing <= 1:
            raise ValueError(f"annealing must be a fraction of training in [0, 1], got {self.annealing}")
        if not 0 < self.annealing_start <= 1:
            raise ValueError(f"annealing_start must be in (0, 1], got {self.annealing_start}")
        if not 0 <= self.kl_warmup <= 1:
            raise ValueError(f"kl_warmup must be a fraction of training in [0, 1], got {self.kl_warmup}")
        if self.beta < 0:
            raise ValueError(f"beta must be >= 0, got {self.beta}")
        if self.latent_resample not in ("step", "episode"):
            raise ValueError(f"latent_resample must be 'step' or 'episode', got {self.latent_resample!r}")
        if not 0 < self.temperature_end <= self.temperature_start:
            raise ValueError(
                f"need 0 < temperature_end <= temperature_start, got {self.temperature_end} and {self.temperature_start}"
            )


class VariationalHead(Head):
    config_class = VariationalConfig
    takes_bins = True

    def __init__(self, feature_dim: int, spec: ActionSpec, config: VariationalConfig):
        super().__init__(feature_dim, spec, config)
        self.config: VariationalConfig = config
        self.latent = config.latent
        size = config.latent_size
        posterior_out = size if self.latent == "categorical" else 2 * size
        self.posterior = mlp([feature_dim + encoding_width(spec.dims), *config.hidden_sizes, posterior_out])
        self.prior = mlp([feature_dim, *config.hidden_sizes, posterior_out]) if config.prior == "learned" else None
        # A categorical z reaches the decoder through a unit-scale embedding: at the first layer's default scale the
        # K decoders start out nearly identical, their responsibilities stay uniform, and z is never put to use.
        self.embedding = None
        if self.latent == "categorical":
            self.embedding = nn.Linear(size, LATENT_EMBEDDING, bias=False)
            nn.init.normal_(self.embedding.weight)
        embedded = LATENT_EMBEDDING if self.embedding is not None else size
        decoder_input = feature_dim + embedded
        self.decoder = self._make_decoder(config.decoder, decoder_input)

    def _make_decoder(self, decoder: str, input_size: int) -> Factorized | AutoregressiveHead:
        if decoder == "autoregressive":
            shared = {f.name: getattr(self.config, f.name) for f in dataclasses.fields(IndependentConfig)}
            return AutoregressiveHead(input_size, self.spec, AutoregressiveConfig(**shared))
        return Factorized(input_size, self.spec, self.config.hidden_sizes, self.config)

    @classmethod
    def settle(cls, config: VariationalConfig, spec: ActionSpec, shown: BinsShown) -> VariationalConfig:
        latent = config.latent
        if latent == "auto":
            latent = "gaussian" if all(d.kind == "continuous" for d in spec.dims) else "categorical"
        decoder = config.decoder
        if decoder == "auto":  # keyboard-like bins are categories in all but name
            categories = spec.all_categorical and (not spec.from_continuous or bool(shown.exact))
            decoder = "factorized" if categories else "autoregressive"
        config = settle_within_bin(config, shown, modelled=False)
        return dataclasses.replace(config, latent=latent, decoder=decoder)

    def initialize_from_data(self, actions: torch.Tensor) -> None:
        self.decoder.initialize_from_data(actions)

    def _decoder_input(self, features: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return torch.cat([features, z if self.embedding is None else self.embedding(z)], dim=1)

    def _posterior(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.posterior(torch.cat([features, encode_actions(self.spec.dims, actions)], dim=1))

    def _prior(self, features: torch.Tensor) -> torch.Tensor:
        """Prior parameters in the posterior's layout: logits, or (mean, log_var); fixed ones are zeros."""
        if self.prior is not None:
            return self.prior(features)
        width = self.config.latent_size * (1 if self.latent == "categorical" else 2)
        return torch.zeros(len(features), width, device=features.device)

    def _kl(self, posterior: torch.Tensor, prior: torch.Tensor) -> torch.Tensor:
        if self.latent == "categorical":
            log_q, log_p = F.log_softmax(posterior, dim=-1), F.log_softmax(prior, dim=-1)
            return (log_q.exp() * (log_q - log_p)).sum(-1)
        (q_mean, q_log_var), (p_mean, p_log_var) = posterior.chunk(2, dim=-1), prior.chunk(2, dim=-1)
        return 0.5 * (p_log_var - q_log_var + (q_log_var.exp() + (q_mean - p_mean) ** 2) / p_log_var.exp() - 1).sum(-1)

    def _log_likelihood_per_latent(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log p(a | o, z = k) for every category k of a categorical latent, (B, K), in one decoder pass."""
        size, batch = self.config.latent_size, len(features)
        z = torch.eye(size, device=features.device).repeat(batch, 1)  # row b * K + k is category k
        x = self._decoder_input(features.repeat_interleave(size, dim=0), z)
        return self.decoder.log_prob(x, actions.repeat_interleave(size, dim=0)).view(batch, size)

    def loss(self, features, actions, progress):
        cfg = self.config
        posterior = self._posterior(features, actions)
        if self.latent == "categorical" and cfg.estimator == "exact":
            joint = F.log_softmax(self._prior(features), dim=-1) + self._log_likelihood_per_latent(features, actions)
            nll = -torch.logsumexp(joint, dim=-1).mean()  # -log p(a|o), summed over z exactly
            t = cfg.annealing_start ** max(0.0, 1 - progress / cfg.annealing) if cfg.annealing > 0 else 1.0
            objective = -torch.logsumexp(t * joint, dim=-1).mean() / t  # the NLL itself once annealing is over
            # q is fitted to the exact (tempered) posterior; it does not shape the prior or decoder, whose gradients
            # are exact.
            posterior_fit = -(F.softmax(t * joint.detach(), dim=-1) * F.log_softmax(posterior, dim=-1)).sum(-1).mean()
            return objective + posterior_fit, {"nll": nll.item(), "posterior_fit": posterior_fit.item()}
        if self.latent == "categorical":
            temperature = cfg.temperature_start * (cfg.temperature_end / cfg.temperature_start) ** progress
            z = F.gumbel_softmax(posterior, tau=temperature, hard=True)
        else:
            mean, log_var = posterior.chunk(2, dim=-1)
            z = mean + (0.5 * log_var).exp() * torch.randn_like(mean)
        nll = -self.decoder.log_prob(self._decoder_input(features, z), actions).mean()
        kl = self._kl(posterior, self._prior(features)).mean()
        weight = cfg.beta * min(1.0, progress / cfg.kl_warmup) if cfg.kl_warmup > 0 else cfg.beta
        return nll + weight * kl, {"nll": nll.item(), "kl": kl.item(), "kl_weight": weight}

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log p(a|o) per row: exact for a categorical z (summed over it); for a Gaussian z the ELBO (beta = 1), a
        lower bound, from 16 fixed posterior draws."""
        if self.latent == "categorical":
            prior = F.log_softmax(self._prior(features), dim=-1)
            return torch.logsumexp(prior + self._log_likelihood_per_latent(features, actions), dim=-1)
        posterior = self._posterior(features, actions)
        mean, log_var = posterior.chunk(2, dim=-1)
        noise = torch.randn(16, *mean.shape, generator=torch.Generator().manual_seed(0)).to(features.device)
        expected = torch.stack(
            [self.decoder.log_prob(self._decoder_input(features, mean + (0.5 * log_var).exp() * e), actions) for e in noise]
        ).mean(0)
        return expected - self._kl(posterior, self._prior(features))

    def mixture_parameters(self, features, actions, generator=None):
        return self.decoder.mixture_parameters(self._decoder_input(features, self._prior_latent(features, generator)), actions)

    def sample(self, features, generator=None, latent: torch.Tensor | None = None):
        """Actions given z ~ p(z | o), or given `latent` (one z per row, from `draw_latent`) where one is kept."""
        z = self._prior_latent(features, generator) if latent is None else latent
        return self.decoder.sample(self._decoder_input(features, z), generator)

    @property
    def keeps_episode_latent(self) -> bool:
        """Whether a rollout draws z once per episode (`VariationalConfig.latent_resample`) and passes it back to
        `sample`."""
        return self.config.latent_resample == "episode"

    def draw_latent(self, features: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """z ~ p(z | o), one per row: a one-hot or a Gaussian vector."""
        return self._prior_latent(features, generator)

    def _prior_latent(self, features: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """z ~ p(z | o), one per row: a one-hot or a Gaussian vector."""
        size, batch = self.config.latent_size, len(features)
        prior = self._prior(features)
        if self.latent == "categorical":
            index = (nucleus(prior, self.config.top_p) + gumbel((batch, size), generator, features.device)).argmax(-1)
            z = F.one_hot(index, size).float()
        else:
            mean, log_var = prior.chunk(2, dim=-1)
            z = mean + (0.5 * log_var).exp() * normal((batch, size), generator, features.device)
        return z

"""The interface every action head implements, so the trainer, the policy and the tests treat them alike."""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, NamedTuple

import torch
from torch import nn

from stochact.model.encoders import layer_sizes
from stochact.model.spaces import ActionSpec
from stochact.training import distributed

OptimizerFactory = Callable[..., torch.optim.Optimizer]
"""`make_optimizer(parameters, lr_scale=1.0, **adam_options)`: the trainer's Adam at its learning rate times
`lr_scale`, so the trainer owns the optimiser and its rate and a head only says what it updates."""


@dataclass
class HeadConfig:
    """Fields every head has; each head's config subclasses this and documents its own."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layers of the head's MLP(s), at least one."""

    def __post_init__(self) -> None:
        self.hidden_sizes = layer_sizes("hidden_sizes", self.hidden_sizes, allow_empty=False)


class BinsShown(NamedTuple):
    """What the demonstrations show about the binned action dimensions, for the choices a head settles from data
    before it is built (`Head.settle`)."""

    exact: bool | None
    """Whether every binned dimension took at most one value per bin (keyboard-like demonstrations, whose bins are
    categories in all but name); None when nothing is binned or no demonstrations were given."""
    smooth_dims: tuple[int, ...] | None
    """The head-layout dimensions whose position inside the bin reaches the head (`within_bin="learned"`); None when
    that depends on demonstrations that were not given."""


class Head(nn.Module, abc.ABC):
    """Maps encoder features to a distribution over joint actions.

    Actions inside a head are float tensors (B, D): category indices for categorical dimensions, normalised values
    for continuous ones (see `stochact.model.spaces`).
    """

    config_class: ClassVar[type[HeadConfig]] = HeadConfig
    takes_bins: ClassVar[bool] = False
    """Whether the head models categorical dimensions by likelihood, so that continuous dimensions are better given
    to it binned (`stochact.model.action_bins`, with `continuous="auto"`)."""
    smooth_as_values: ClassVar[bool] = False
    """For a head that takes bins: whether `continuous="auto"` gives it smooth dimensions (more distinct values than
    bins) as values, for its own Gaussian mixture, rather than binned."""

    def __init__(self, feature_dim: int, spec: ActionSpec, config: HeadConfig):
        super().__init__()
        self.check_supported(spec)
        self.spec = spec
        self.config = config

    @classmethod
    def check_supported(cls, spec: ActionSpec) -> None:
        """Raise ValueError if this head cannot model `spec` (override where a head is restricted)."""

    @classmethod
    def settle(cls, config: HeadConfig, spec: ActionSpec, shown: BinsShown) -> HeadConfig:
        """`config` with every choice it leaves to the data ("auto") made, for the head-layout `spec`; a head whose
        architecture depends on such a choice overrides this. Called before the head is built, and again (changing
        nothing) on a config that was settled already."""
        return config

    def initialize_from_data(self, actions: torch.Tensor) -> None:
        """Data-dependent initialisation from the standardised head-layout demonstrations (B, D), once, before
        training; by default none."""

    def loss(self, features: torch.Tensor, actions: torch.Tensor, progress: float) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss on a batch and named metrics; `progress` in [0, 1] is the fraction of training done.

        Used by the default `training_step`; heads that override that (GANs) need not implement it.
        """
        raise NotImplementedError(f"{type(self).__name__} trains through its own training_step")

    @abc.abstractmethod
    def sample(self, features: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """One joint action per row of `features`, (B, D)."""

    def log_prob(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log p(a | o) per row, (B,), where the head makes it tractable."""
        raise NotImplementedError(f"the {type(self).__name__} has no tractable log-likelihood")

    def validation_loss(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor | None:
        """Mean score on held-out (B, D) actions that model selection minimises: the negative log-likelihood where
        the head makes it tractable, else its training loss as at the end of training. None where neither measures
        the fit (a GAN's losses score its discriminator)."""
        try:
            return -self.log_prob(features, actions).mean()
        except NotImplementedError:
            return self.loss(features, actions, progress=1.0)[0]

    def mixture_parameters(
        self, features: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> dict[int, torch.Tensor]:
        """{dimension: its Gaussian-mixture parameters (B, 3K) as [logits; means; log stds]} for the dimensions the
        head models with a mixture, given `actions` where the parameters depend on other dimensions; {} for heads
        without mixtures. For diagnosing collapse (`stochact.analysis.diagnostics`)."""
        return {}

    def configure_optimizers(
        self, encoder_parameters: list[nn.Parameter], make_optimizer: OptimizerFactory
    ) -> dict[str, torch.optim.Optimizer]:
        """One Adam over the encoder and the head together (the paper trains every network with Adam).

        The encoder's parameters are the ones whose features `training_step` receives: a head that updates them
        puts them in one of its optimisers.
        """
        return {"policy": make_optimizer([*encoder_parameters, *self.parameters()])}

    def training_step(
        self,
        features: torch.Tensor,
        actions: torch.Tensor,
        optimizers: dict[str, torch.optim.Optimizer],
        progress: float,
        max_grad_norm: float | None = None,
    ) -> dict[str, Any]:
        """One update on a batch, given the encoder's features of its observations (with their graph, so that the
        loss trains the encoder too); heads with several optimisers (GANs) override this."""
        loss, metrics = self.loss(features, actions, progress)
        optimizer = optimizers["policy"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        metrics = {**metrics, **average_and_clip_gradients(optimizer, max_grad_norm)}
        optimizer.step()
        return {"loss": loss.item(), **metrics}


def average_and_clip_gradients(optimizer: torch.optim.Optimizer, max_grad_norm: float | None) -> dict[str, float]:
    """Ready `optimizer`'s gradients for its step; every head calls this between backward and `optimizer.step()`.

    Under torchrun the gradients are first averaged over processes (`stochact.training.distributed`), so clipping sees the
    global batch's. Clipping the norm keeps one batch with an extreme likelihood (a narrow mixture component meeting
    an off-atom target) from undoing the steps before it. Returns the norm before clipping.
    """
    params = [p for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
    distributed.average_gradients(params)
    if max_grad_norm is None:
        return {}
    return {"grad_norm": float(torch.nn.utils.clip_grad_norm_(params, max_grad_norm))}

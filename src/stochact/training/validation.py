"""Validation on held-out demonstration episodes, and the choice of the best checkpoint.

Whole episodes are held out, not random samples: consecutive steps of one episode are nearly identical, so a
random split would score the policy on states it trained on. The score is the head's own held-out loss
(`Head.validation_loss`: the NLL where tractable), measured under fixed noise so that two steps' scores compare
the weights and not the draws. Rollouts in the task (`stochact.evaluation.evaluate`) are opt-in: they measure what matters
but cost seconds per episode.

The best checkpoint is the one with the lowest validation loss; with rollouts enabled, the one with the highest
rollout success (ties: the lower validation loss, then the earlier step), considered at the rollout steps only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from stochact.training.checkpoint import preserved_rng
from stochact.model.policy import Policy

VALIDATION_BATCH = 4096
"""Held-out samples scored per forward pass (bounds memory on image datasets)."""


@dataclass
class ValidationConfig:
    """Held-out episodes, how often they are scored, and which checkpoint counts as best."""

    fraction: float = 0.1
    """Share of the episodes held out (rounded, at least one; chosen by the training seed); 0 holds none out."""
    every: int = 250
    """Steps between validation losses (also scored at the first and the last step)."""
    rollout_env: str | None = None
    """Gymnasium id to roll the policy out in every `rollout_every` steps; None: no rollouts (they are slow)."""
    rollout_env_kwargs: dict[str, Any] = field(default_factory=dict)
    rollout_every: int = 1000
    """Steps between rollout evaluations (also at the last step)."""
    rollout_episodes: int = 20
    rollout_seed: int = 100_000
    """First episode seed of the rollouts, far from the demonstrations' (collection starts at seed 0)."""

    def __post_init__(self) -> None:
        if not 0 <= self.fraction < 1:
            raise ValueError(f"validation fraction must be in [0, 1) (0 disables it), got {self.fraction}")
        for name in ("every", "rollout_every", "rollout_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"ValidationConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.fraction == 0 and self.rollout_env is None:
            raise ValueError("validation with fraction 0 and no rollout_env measures nothing; pass validation=None")

    @property
    def criterion(self) -> str:
        return "val_loss" if self.rollout_env is None else "val_success"


def split_episodes(episode_index: np.ndarray, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices (training, held out), holding out round(fraction * episodes) whole episodes (at least one)."""
    episodes = np.unique(episode_index)
    if fraction == 0:
        return np.arange(len(episode_index)), np.arange(0)
    held_out = max(1, round(fraction * len(episodes)))
    if held_out >= len(episodes):
        raise ValueError(
            f"validation fraction {fraction} holds out {held_out} of {len(episodes)} episode(s), leaving none to train "
            "on; record more episodes or set the validation fraction to 0"
        )
    chosen = np.random.default_rng(seed).choice(episodes, held_out, replace=False)
    is_held_out = np.isin(episode_index, chosen)
    return np.flatnonzero(~is_held_out), np.flatnonzero(is_held_out)


class Validator:
    """Scores the policy on the held-out episodes (and in rollouts) and remembers the best result so far."""

    def __init__(
        self, config: ValidationConfig, policy: Policy, observations: dict[str | None, torch.Tensor], actions: torch.Tensor,
        steps: int,
    ):
        self.config = config
        self.policy = policy
        self.observations = observations
        self.actions = actions  # head layout, (N, D)
        self.steps = steps
        self.best: dict[str, Any] | None = None

    def due(self, step: int) -> bool:
        last = step == self.steps - 1
        return (len(self.actions) > 0 and (step % self.config.every == 0 or last)) or self._rollout_due(step)

    def _rollout_due(self, step: int) -> bool:
        config = self.config
        return config.rollout_env is not None and ((step + 1) % config.rollout_every == 0 or step == self.steps - 1)

    def measure(self, step: int) -> tuple[dict[str, float], bool]:
        """The step's validation metrics, and whether they make it the best step so far."""
        self.policy.eval()
        try:
            with preserved_rng(self.policy.device):
                metrics = {}
                if len(self.actions) > 0 and (loss := self._held_out_loss()) is not None:
                    metrics["val_loss"] = loss
                if self._rollout_due(step):
                    metrics["val_success"] = self._rollout_success()
        finally:
            self.policy.train()
        if self.config.criterion not in metrics:
            return metrics, False
        candidate = {"step": step, "criterion": self.config.criterion, **metrics}
        improved = self.best is None or _rank(candidate) < _rank(self.best)
        if improved:
            self.best = candidate
        return metrics, improved

    @torch.no_grad()
    def _held_out_loss(self) -> float | None:
        torch.manual_seed(0)  # the same noise at every step (diffusion's noise levels, a VAE's latent draws)
        total = 0.0
        for start in range(0, len(self.actions), VALIDATION_BATCH):
            rows = slice(start, start + VALIDATION_BATCH)
            features = self.policy.encoder({key: value[rows] for key, value in self.observations.items()})
            loss = self.policy.head.validation_loss(features, self.actions[rows])
            if loss is None:
                return None
            total += float(loss) * len(features)
        return total / len(self.actions)

    def _rollout_success(self) -> float:
        from stochact.evaluation.evaluate import evaluate

        config = self.config
        result = evaluate(
            self.policy, config.rollout_env, config.rollout_env_kwargs, config.rollout_episodes, seed=config.rollout_seed,
            num_envs=1, fidelity=None, diagnostics=None,
        )
        if result.success_rate is None:
            raise ValueError(f"{config.rollout_env} reports no success signal, so rollouts cannot select a checkpoint")
        return result.success_rate


def _rank(result: dict[str, Any]) -> tuple[float, ...]:
    """Smaller is better: higher success first (when measured), then lower loss, then earlier."""
    loss = result.get("val_loss", float("inf"))
    if result["criterion"] == "val_success":
        return (-result["val_success"], loss, result["step"])
    return (loss, result["step"])

"""How a policy is fitted: the settings of `stochact.train` as one dataclass, the `training` part of a run config.

`train(policy, demos, steps=..., lr=...)` checks its keyword arguments by building a `TrainingConfig`, so a value is
refused by the same rule whether it came from Python, the command line or a run.json.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stochact.training.averaging import check_decay
from stochact.training.checkpoint import DEFAULT_CHECKPOINT_EVERY
from stochact.training.validation import ValidationConfig

DEFAULT_BATCH_SIZE = 64
"""The batch when `batch_size` is not given, whatever the dataset's size (rows are drawn with replacement)."""


@dataclass
class TrainingConfig:
    """How long and how the policy is fitted, and what the run checks and logs along the way."""

    steps: int = 2000
    """Gradient steps."""
    seed: int = 0
    """Seeds the weights, the batches and the validation split."""
    batch_size: int | None = None
    """Samples per gradient step, drawn with replacement, at most the dataset's sample count; None: 64, settled
    when the dataset is opened."""
    lr: float = 1e-3
    """Adam's learning rate (a head may scale it, e.g. the GANs)."""
    max_grad_norm: float | None = 10.0
    """Clip the gradient norm to this (None: no clipping): one extreme batch cannot undo the steps before it."""
    ema_decay: float | None = None
    """Save the moving average of the weights with this decay (e.g. 0.995) instead of the last step's."""
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    """Steps between the resumable checkpoints in the output folder's last/."""
    log_every: int = 50
    """Steps between the records of metrics.jsonl."""
    val_fraction: float = 0.0
    """Share of the episodes held out for the validation loss that picks the output folder's best/ (e.g. 0.1).
    0: train on every episode, as with the paper's 10-15 demonstrations."""
    val_every: int = ValidationConfig.every
    """Steps between validation losses."""
    rollout_every: int | None = None
    """Also roll the policy out in the dataset's env every N steps; best/ is then the most successful (slow)."""
    rollout_episodes: int = ValidationConfig.rollout_episodes
    """Episodes per rollout evaluation."""
    tensorboard: Path | None = None
    """Also log the training metrics for TensorBoard to this folder."""

    def __post_init__(self) -> None:
        for name in ("steps", "checkpoint_every", "log_every", "val_every", "rollout_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"training.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("batch_size", "rollout_every"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ValueError(f"training.{name} must be >= 1 or None, got {getattr(self, name)}")
        if not 0 <= self.seed < 2**32:
            raise ValueError(f"training.seed must be in [0, 2**32), got {self.seed}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise ValueError(f"training.lr must be a finite number > 0, got {self.lr}")
        if self.max_grad_norm is not None and not (math.isfinite(self.max_grad_norm) and self.max_grad_norm > 0):
            raise ValueError(f"training.max_grad_norm must be a finite number > 0 or None, got {self.max_grad_norm}")
        if self.ema_decay is not None:
            check_decay(self.ema_decay, "training.ema_decay")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"training.val_fraction must be in [0, 1), got {self.val_fraction}")

    def train_options(self) -> dict[str, Any]:
        """These settings as `stochact.train`'s keyword arguments (with the batch size settled to its default)."""
        return dict(
            steps=self.steps, batch_size=self.batch_size or DEFAULT_BATCH_SIZE, seed=self.seed, lr=self.lr,
            max_grad_norm=self.max_grad_norm, ema_decay=self.ema_decay, checkpoint_every=self.checkpoint_every,
            log_every=self.log_every, tensorboard_dir=self.tensorboard,
        )

    def validation(self, env_args: dict[str, Any]) -> ValidationConfig | None:
        """The held-out validation these settings ask for on a dataset with `env_args`; None for none."""
        if self.val_fraction == 0 and self.rollout_every is None:
            return None
        rollouts = {}
        if self.rollout_every is not None:
            if not env_args.get("env_name"):
                raise ValueError("training.rollout_every needs a dataset that names its environment; this one names none")
            rollouts = dict(
                rollout_env=env_args["env_name"], rollout_env_kwargs=env_args.get("env_kwargs") or {},
                rollout_every=self.rollout_every, rollout_episodes=self.rollout_episodes,
            )
        return ValidationConfig(fraction=self.val_fraction, every=self.val_every, **rollouts)

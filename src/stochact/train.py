"""The one training loop every method shares: sample a batch, let the head take its update step, log.

Methods differ only inside `Head.training_step` (a GAN owns two optimisers there); nothing here knows which
method it trains. Checkpoints and resuming live in `stochact.checkpoint`, held-out validation and the choice of the
best checkpoint in `stochact.validation`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from stochact import checkpoint
from stochact.checkpoint import DEFAULT_CHECKPOINT_EVERY
from stochact.data.demonstrations import Demonstrations
from stochact.policy import Policy
from stochact.validation import ValidationConfig, Validator, split_episodes


def train(
    policy: Policy,
    demos: Demonstrations,
    steps: int = 2000,
    batch_size: int = 64,
    seed: int = 0,
    lr: float = 1e-3,
    max_grad_norm: float | None = 10.0,
    device: str | torch.device | None = None,
    log_path: str | os.PathLike | None = None,
    log_every: int = 50,
    progress: bool = True,
    tensorboard_dir: str | os.PathLike | None = None,
    *,
    episode_index: np.ndarray | None = None,
    validation: ValidationConfig | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY,
    resume: bool = False,
) -> list[dict[str, float]]:
    """Fit `policy` to `demos` with Adam; returns the logged metrics (also written as JSONL to `log_path`).

    Deterministic on CPU for a given seed. Normalisation statistics are recomputed from the training rows first.
    Gradients are clipped to `max_grad_norm` (None: no clipping), which keeps rare extreme batches from undoing
    training.

    `validation` holds out whole episodes (`episode_index`: each row's episode, `DatasetInfo.episode_index()`) and
    logs `val_loss` (and `val_success` with rollouts) in the step's record; see `stochact.validation`. None (the
    default here; the CLI's default holds out 10%) trains on every row. With `checkpoint_dir`, the run writes
    `checkpoint_dir/last/` every `checkpoint_every` steps and at the end, and `checkpoint_dir/best/` whenever
    validation finds a better policy (layout in `stochact.checkpoint`); `resume=True` continues from `last/`.
    A GAN has no validation loss, so without rollouts it gets no `best/`.
    """
    if max_grad_norm is not None and max_grad_norm <= 0:
        raise ValueError(f"max_grad_norm must be positive or None, got {max_grad_norm}")
    if steps < 1 or batch_size < 1 or lr <= 0 or log_every < 1 or checkpoint_every < 1:
        raise ValueError(
            f"need steps, batch_size, log_every, checkpoint_every >= 1 and lr > 0; got {steps}, {batch_size}, "
            f"{log_every}, {checkpoint_every}, {lr}"
        )
    if resume and checkpoint_dir is None:
        raise ValueError("resume=True needs the checkpoint_dir to resume from")
    if device is not None:
        policy.to(device)
    observations = policy.observation_tensors(demos.observations)
    raw_actions = torch.as_tensor(policy.action_spec.to_model(demos.actions), device=policy.device)
    num_observations = len(next(iter(observations.values())))
    if len(raw_actions) != num_observations:
        raise ValueError(f"demonstrations have {num_observations} observations but {len(raw_actions)} actions")
    held_out = np.arange(0)
    if validation is not None:
        if episode_index is None or len(episode_index) != num_observations:
            raise ValueError(f"validation holds out whole episodes: pass episode_index, one episode per row ({num_observations})")
        rows, held_out = split_episodes(np.asarray(episode_index), validation.fraction, seed)
        observations, val_observations = _rows(observations, rows), _rows(observations, held_out)
        raw_actions, val_raw_actions = raw_actions[rows], raw_actions[held_out]
    policy.fit_normalization(observations, raw_actions)
    actions = policy.to_head(raw_actions)
    validator = None
    if validation is not None:
        validator = Validator(validation, policy, val_observations, policy.to_head(val_raw_actions), steps)

    torch.manual_seed(seed)
    batches = torch.Generator().manual_seed(seed)
    optimizers = policy.head.configure_optimizers(policy, lr)
    run_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
    settings = checkpoint.run_key(
        policy, steps=steps, batch_size=batch_size, seed=seed, lr=lr, max_grad_norm=max_grad_norm,
        validation=dataclasses.asdict(validation) if validation is not None else None,
        data=_fingerprint(demos, held_out),
    )
    done = checkpoint.Progress()
    if resume:
        done = checkpoint.restore(run_dir, policy, optimizers, batches, settings, steps)
        if validator is not None:
            validator.best = done.best
    elif run_dir is not None:
        checkpoint.clear(run_dir)
    history = done.history
    log_file = None
    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        log_file = open(log_path, "w")
        log_file.writelines(json.dumps(record) + "\n" for record in history)
    writer = None
    if tensorboard_dir is not None:
        from torch.utils.tensorboard import SummaryWriter  # optional dependency: pip install tensorboard

        writer = SummaryWriter(str(tensorboard_dir), purge_step=done.step or None)

    policy.train()
    start = time.perf_counter()
    try:
        bar = tqdm(range(done.step, steps), desc=f"train {policy.method}", disable=not progress, leave=False)
        for step in bar:
            index = torch.randint(len(actions), (batch_size,), generator=batches).to(policy.device)
            batch = {key: value[index] for key, value in observations.items()}
            metrics = policy.head.training_step(
                policy, batch, actions[index], optimizers, step / steps, max_grad_norm=max_grad_norm
            )
            validated = validator is not None and validator.due(step)
            if validated:
                val_metrics, improved = validator.measure(step)
                metrics = {**metrics, **val_metrics}
                if improved and run_dir is not None:
                    checkpoint.save_best(run_dir, policy, validator.best)
            if step % log_every == 0 or step == steps - 1 or validated:
                elapsed = time.perf_counter() - start
                record = {"step": step, **metrics, "samples_per_s": (step + 1 - done.step) * batch_size / max(elapsed, 1e-9)}
                history.append(record)
                bar.set_postfix(loss=f"{metrics['loss']:.4f}")
                if log_file is not None:
                    log_file.write(json.dumps(record) + "\n")
                    log_file.flush()
                if writer is not None:
                    for name, value in record.items():
                        if name != "step":
                            writer.add_scalar(f"train/{name}", value, step)
            if run_dir is not None and ((step + 1) % checkpoint_every == 0 or step == steps - 1):
                best = validator.best if validator is not None else None
                checkpoint.save(run_dir, policy, optimizers, batches, checkpoint.Progress(step + 1, history, best), settings)
    finally:
        policy.eval()
        if log_file is not None:
            log_file.close()
        if writer is not None:
            writer.close()
    return history


def _rows(observations: dict[str | None, torch.Tensor], rows: np.ndarray) -> dict[str | None, torch.Tensor]:
    index = torch.as_tensor(rows, device=next(iter(observations.values())).device)
    return {key: value[index] for key, value in observations.items()}


def _fingerprint(demos: Demonstrations, held_out: np.ndarray) -> dict[str, object]:
    """Enough of the data to tell a resumed run it is being fed another dataset (or another split)."""
    digest = hashlib.sha256(np.ascontiguousarray(demos.actions).tobytes())
    digest.update(np.ascontiguousarray(held_out).tobytes())
    return {"samples": len(demos), "actions_sha256": digest.hexdigest()}

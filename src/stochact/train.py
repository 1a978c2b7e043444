"""The one training loop every method shares: sample a batch, let the head take its update step, log.

Methods differ only inside `Head.training_step` (a GAN owns two optimisers there); nothing here knows which
method it trains. Checkpoints and resuming live in `stochact.checkpoint`, held-out validation and the choice of the
best checkpoint in `stochact.validation`. The batches come from memory or, for a `StreamingDemonstrations`, from
loader workers reading the file; under torchrun each process trains on its share of every batch
(`stochact.distributed`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
from tqdm.auto import tqdm

from stochact import checkpoint, chunking, distributed
from stochact.averaging import WeightAverage, check_decay
from stochact.checkpoint import DEFAULT_CHECKPOINT_EVERY
from stochact.data.batches import GlobalBatches
from stochact.data.demonstrations import Demonstrations
from stochact.data.streaming import StreamingConfig, StreamingDemonstrations, streamed_batches
from stochact.heads.base import Batch
from stochact.policy import Policy
from stochact.validation import ValidationConfig, Validator, split_episodes


def train(
    policy: Policy,
    demos: Demonstrations | StreamingDemonstrations,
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
    streaming: StreamingConfig = StreamingConfig(),
    ema_decay: float | None = None,
) -> list[dict[str, float]]:
    """Fit `policy` to `demos` with Adam; returns the logged metrics (also written as JSONL to `log_path`).

    Deterministic on CPU for a given seed, streamed or not. Normalisation statistics are recomputed from the
    training rows first. Gradients are clipped to `max_grad_norm` (None: no clipping), which keeps rare extreme
    batches from undoing training.

    `validation` holds out whole episodes (`episode_index`: each row's episode, `DatasetInfo.episode_index()`) and
    logs `val_loss` (and `val_success` with rollouts) in the step's record; see `stochact.validation`. None (the
    default, as in the CLI) trains on every row. With `checkpoint_dir`, the run writes
    `checkpoint_dir/last/` every `checkpoint_every` steps and at the end, and `checkpoint_dir/best/` whenever
    validation finds a better policy (layout in `stochact.checkpoint`); `resume=True` continues from `last/`.
    A GAN has no validation loss, so without rollouts it gets no `best/`. A streamed dataset's held-out episodes
    are read into memory for validation. A policy with `chunk_size` > 1 learns each row's next actions within its
    episode (`stochact.chunking.chunk_rows`), so it needs `episode_index` too.

    `ema_decay` (e.g. 0.995; None: off) hands back the exponential moving average of the weights instead of the
    last step's (`stochact.averaging`); validation then scores the average, and checkpoints keep it.

    Under torchrun `batch_size` is the global batch, split between the processes; only rank 0 logs and writes
    checkpoints, and every process returns the metrics averaged over processes.
    """
    if max_grad_norm is not None and max_grad_norm <= 0:
        raise ValueError(f"max_grad_norm must be positive or None, got {max_grad_norm}")
    if steps < 1 or batch_size < 1 or lr <= 0 or log_every < 1 or checkpoint_every < 1:
        raise ValueError(
            f"need steps, batch_size, log_every, checkpoint_every >= 1 and lr > 0; got {steps}, {batch_size}, "
            f"{log_every}, {checkpoint_every}, {lr}"
        )
    if ema_decay is not None:
        check_decay(ema_decay)
    if resume and checkpoint_dir is None:
        raise ValueError("resume=True needs the checkpoint_dir to resume from")
    if policy.chunk_size > 1 and episode_index is None:
        raise ValueError(f"chunk_size {policy.chunk_size} needs the episode boundaries: pass episode_index=info.episode_index()")
    device = device or distributed.device()
    if device is not None:
        policy.to(device)
    rows, held_out = None, np.arange(0)
    if validation is not None:
        if episode_index is None or len(episode_index) != len(demos):
            raise ValueError(f"validation holds out whole episodes: pass episode_index, one episode per row ({len(demos)})")
        rows, held_out = split_episodes(np.asarray(episode_index), validation.fraction, seed)
    if isinstance(demos, StreamingDemonstrations):
        data: _InMemory | _Streamed = _Streamed(policy, demos, rows, streaming, episode_index)
    else:
        data = _InMemory(policy, demos, rows, episode_index)
    distributed.broadcast_module(policy)
    average = WeightAverage(policy, ema_decay) if ema_decay is not None else None
    validator = None
    if validation is not None:
        val_observations, val_actions = data.rows(held_out)
        validator = Validator(validation, average.average if average else policy, val_observations, val_actions, steps)

    torch.manual_seed(seed + distributed.rank())  # each process its own noise, as rows of one batch get their own
    batches = torch.Generator().manual_seed(seed)
    optimizers = policy.head.configure_optimizers(policy, lr)
    main = distributed.is_main()
    run_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
    settings = checkpoint.run_key(
        policy, steps=steps, batch_size=batch_size, seed=seed, lr=lr, max_grad_norm=max_grad_norm,
        validation=dataclasses.asdict(validation) if validation is not None else None,
        data=_fingerprint(demos, held_out), **({"ema_decay": ema_decay} if ema_decay is not None else {}),
    )
    done = checkpoint.Progress()
    if resume:
        done = checkpoint.restore(run_dir, policy, optimizers, batches, settings, steps, average)
        if validator is not None:
            validator.best = done.best
    elif run_dir is not None and main:
        checkpoint.clear(run_dir)
    history = done.history
    log_file = None
    if log_path is not None and main:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        log_file = open(log_path, "w")
        log_file.writelines(json.dumps(record) + "\n" for record in history)
    writer = None
    if tensorboard_dir is not None and main:
        from torch.utils.tensorboard import SummaryWriter  # optional dependency: pip install tensorboard

        writer = SummaryWriter(str(tensorboard_dir), purge_step=done.step or None)

    # The loader reads ahead from a copy of the batch generator; `batches` itself advances one draw per step
    # trained, so that a checkpoint resumes at the next batch.
    sampler = GlobalBatches(
        data.num_samples, batch_size, steps - done.step, torch.Generator().set_state(batches.get_state()),
        distributed.rank(), distributed.world_size(), data.window,
    )
    source = data.batches(sampler)
    policy.train()
    start = time.perf_counter()
    try:
        bar = tqdm(range(done.step, steps), desc=f"train {policy.method}", disable=not (progress and main), leave=False)
        for step, (batch, batch_actions) in zip(bar, source):
            sampler.draw(batches)
            metrics = policy.head.training_step(
                policy, batch, batch_actions, optimizers, step / steps, max_grad_norm=max_grad_norm
            )
            if average is not None:
                average.update(policy)
                if step == steps - 1:
                    average.copy_to(policy)
            if step == done.step:
                distributed.check_in_sync(policy)
            validated = validator is not None and validator.due(step)
            if validated:
                val_metrics, improved = validator.measure(step)
                metrics = {**metrics, **val_metrics}
                if improved and run_dir is not None and main:
                    checkpoint.save_best(run_dir, validator.policy, validator.best)
            if step % log_every == 0 or step == steps - 1 or validated:
                metrics = distributed.mean_metrics(metrics)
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
            if run_dir is not None and main and ((step + 1) % checkpoint_every == 0 or step == steps - 1):
                best = validator.best if validator is not None else None
                checkpoint.save(run_dir, policy, optimizers, batches, checkpoint.Progress(step + 1, history, best), settings, average)
    finally:
        source.close()
        policy.eval()
        if log_file is not None:
            log_file.close()
        if writer is not None:
            writer.close()
    return history


class _InMemory:
    """The training rows as tensors on the policy's device, with their targets (actions, or chunks of them) in the
    head's layout; fits the normalisation (and the bins) on them first."""

    window = 1

    def __init__(self, policy: Policy, demos: Demonstrations, rows: np.ndarray | None, episode_index: np.ndarray | None):
        self.observations = policy.observation_tensors(demos.observations)
        actions = torch.as_tensor(policy.action_spec.to_model(demos.actions), device=policy.device)
        num_observations = len(next(iter(self.observations.values())))
        if len(actions) != num_observations:
            raise ValueError(f"demonstrations have {num_observations} observations but {len(actions)} actions")
        self.actions = chunking.training_targets(actions, episode_index, policy.chunk_size)  # (N, D) or (N, H, D)
        observations, targets = (self.observations, self.actions) if rows is None else self.rows(rows)
        self.num_samples = len(targets)
        policy.fit_normalization(observations, targets)
        self.actions = policy.to_head(self.actions)  # once, not per batch: the bins are fitted now
        self.training = (self.observations, self.actions) if rows is None else self.rows(rows)

    def rows(self, rows: np.ndarray) -> tuple[Batch, torch.Tensor]:
        """Observations and targets of `rows` (dataset row numbers)."""
        index = torch.as_tensor(rows, device=self.actions.device)
        return {key: value[index] for key, value in self.observations.items()}, self.actions[index]

    def batches(self, sampler: GlobalBatches) -> Iterator[tuple[Batch, torch.Tensor]]:
        observations, actions = self.training
        for index in sampler:
            index = index.to(actions.device)
            yield {key: value[index] for key, value in observations.items()}, actions[index]


class _Streamed:
    """A streamed dataset's training rows; fits the normalisation on what is in memory (images need none). The
    targets (actions, or chunks of them, in the head's layout) are in memory too; only the observations are read
    from the file."""

    def __init__(
        self, policy: Policy, demos: StreamingDemonstrations, rows: np.ndarray | None, config: StreamingConfig,
        episode_index: np.ndarray | None,
    ):
        self.policy, self.demos, self.config = policy, demos, config
        self.window = config.window
        self.training_rows = torch.arange(len(demos)) if rows is None else torch.as_tensor(rows)
        self.num_samples = len(self.training_rows)
        vectors = {key: torch.as_tensor(values[self.training_rows], device=policy.device)
                   for key, values in demos.vector_observations().items()}
        actions = torch.as_tensor(policy.action_spec.to_model(demos.actions), device=policy.device)
        self.targets = chunking.training_targets(actions, episode_index, policy.chunk_size)  # (N, D) or (N, H, D)
        policy.fit_normalization(vectors, self.targets[self.training_rows.to(policy.device)])
        self.targets = policy.to_head(self.targets)  # once, not per batch: the bins are fitted now

    def rows(self, rows: np.ndarray) -> tuple[Batch, torch.Tensor]:
        """Observations (read from the file) and targets of `rows` (dataset row numbers)."""
        observations, _ = self.demos[torch.as_tensor(rows)]
        return self.policy.observation_tensors(observations), self.targets[torch.as_tensor(rows, device=self.policy.device)]

    def batches(self, sampler: GlobalBatches) -> Iterator[tuple[Batch, torch.Tensor]]:
        to_read, to_target = itertools.tee(self.training_rows[index] for index in sampler)
        policy = self.policy
        stream = streamed_batches(self.demos, policy.obs_spec, policy.action_spec, to_read, self.config, policy.device)
        try:
            for (observations, _), rows in zip(stream, to_target):
                yield observations, self.targets[rows.to(policy.device)]
        finally:
            stream.close()


def _fingerprint(demos: Demonstrations | StreamingDemonstrations, held_out: np.ndarray) -> dict[str, object]:
    """Enough of the data to tell a resumed run it is being fed another dataset (or another split)."""
    digest = hashlib.sha256(np.ascontiguousarray(demos.actions).tobytes())
    digest.update(np.ascontiguousarray(held_out).tobytes())
    return {"samples": len(demos), "actions_sha256": digest.hexdigest()}

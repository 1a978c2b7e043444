"""The one training loop every method shares: sample a batch, let the head take its update step, log.

Methods differ only inside `Head.training_step` (a GAN owns two optimisers there); nothing here knows which
method it trains. Checkpoints and resuming live in `stochact.training.checkpoint`, held-out validation and the choice of the
best checkpoint in `stochact.training.validation`. The batches come from memory or, for a `StreamingDemonstrations`, from
loader workers reading the file; under torchrun each process trains on its share of every batch
(`stochact.training.distributed`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import time
from pathlib import Path
from typing import IO, Iterator

import numpy as np
import torch
from tqdm.auto import tqdm

from stochact.training import checkpoint, distributed

from stochact.model import chunking
from stochact.training.averaging import WeightAverage
from stochact.training.config import TrainingConfig
from stochact.training.checkpoint import DEFAULT_CHECKPOINT_EVERY
from stochact.data.batches import GlobalBatches
from stochact.data.demonstrations import Demonstrations
from stochact.data.streaming import StreamingConfig, StreamingDemonstrations, streamed_batches
from stochact.model.history import check_windows, history_rows
from stochact.model.previous_actions import PREVIOUS_ACTIONS, demonstrated_previous_actions
from stochact.outputs import write_text
from stochact.model.policy import Policy
from stochact.training.validation import ValidationConfig, Validator, split_episodes

Batch = dict[str | None, torch.Tensor]
"""A batch of observations as the encoder takes it: one tensor per observation entry (None: a plain Box)."""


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
    logs `val_loss` (and `val_success` with rollouts) in the step's record; see `stochact.training.validation`. None (the
    default, as in the CLI) trains on every row. With `checkpoint_dir`, the run writes
    `checkpoint_dir/last/` every `checkpoint_every` steps and at the end, and `checkpoint_dir/best/` whenever
    validation finds a better policy (layout in `stochact.training.checkpoint`); `resume=True` continues from `last/`. A
    fresh run in a folder that holds an earlier run's checkpoints keeps them until its own first `last/` is
    complete, and then removes the earlier `best/` unless it has already written its own.
    A GAN has no validation loss, so without rollouts it gets no `best/`. A streamed dataset's held-out episodes
    are read into memory for validation. A policy with `chunk_size` > 1 learns each row's next actions within its
    episode (`stochact.model.chunking.chunk_rows`), so it needs `episode_index` too, as does a policy with `n_obs_steps` > 1,
    which reads each row's window of observations within its episode (`stochact.model.history.history_rows`).

    A step whose loss or gradient norm is NaN or infinite, or that leaves a weight so, stops the run with a one-line
    ValueError: those weights are not returned as trained nor saved, and `last/` keeps the last good checkpoint.

    `ema_decay` (e.g. 0.995; None: off) hands back the exponential moving average of the weights instead of the
    last step's (`stochact.training.averaging`); validation then scores the average, and checkpoints keep it.

    Under torchrun `batch_size` is the global batch, split between the processes; only rank 0 logs and writes
    checkpoints, and every process returns the metrics averaged over processes.
    """
    TrainingConfig(  # one rule for every value, whether it came from Python, the command line or a run.json
        steps=steps, seed=seed, batch_size=batch_size, lr=lr, max_grad_norm=max_grad_norm, ema_decay=ema_decay,
        checkpoint_every=checkpoint_every, log_every=log_every,
    )
    if resume and checkpoint_dir is None:
        raise ValueError("resume=True needs the checkpoint_dir to resume from")
    if policy.chunk_size > 1 and episode_index is None:
        raise ValueError(f"chunk_size {policy.chunk_size} needs the episode boundaries: pass episode_index=info.episode_index()")
    check_windows(policy.encoder.config, episode_index)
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
    optimizers = make_optimizers(policy, lr)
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
    # A fresh run in a used folder keeps the previous run's checkpoints until its own first one is complete; the
    # previous `best` then goes too, unless this run has already replaced it.
    stale_best = not resume
    history = done.history
    log_file = _open_log(Path(log_path), history) if log_path is not None and main else None
    writer = None
    if tensorboard_dir is not None and main:
        from torch.utils.tensorboard import SummaryWriter  # optional: pip install "stochact[formats]"

        writer = SummaryWriter(str(tensorboard_dir), purge_step=done.step or None)

    # The loader reads ahead from a copy of the batch generator; `batches` itself advances one draw per step
    # trained, so that a checkpoint resumes at the next batch.
    sampler = GlobalBatches(
        data.num_samples, batch_size, steps - done.step, torch.Generator().set_state(batches.get_state()),
        distributed.rank(), distributed.world_size(), data.window,
    )
    source = data.batches(sampler)
    # A step that goes non-finite stops the run. Each process's loss is its own, but the gradient norm is the
    # global batch's, so under torchrun only the norm is watched every step (and the weights at each checkpoint).
    watched = ("loss", "grad_norm") if distributed.world_size() == 1 else ("grad_norm",)
    policy.train()
    start = time.perf_counter()
    try:
        bar = tqdm(range(done.step, steps), desc=f"train {policy.method}", disable=not (progress and main), leave=False)
        for step, (batch, batch_actions) in zip(bar, source):
            sampler.draw(batches)
            features = policy.encoder(batch, augment=True)
            metrics = policy.head.training_step(features, batch_actions, optimizers, step / steps, max_grad_norm)
            if not all(math.isfinite(metrics.get(name, 0.0)) for name in watched):
                _diverged(step, metrics, run_dir)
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
                    stale_best = False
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
            if (step + 1) % checkpoint_every == 0 or step == steps - 1:
                _check_weights(policy, step, run_dir)  # on every process (their weights are the same): all stop together
                if run_dir is not None and main:
                    best = validator.best if validator is not None else None
                    progress_now = checkpoint.Progress(step + 1, history, best)
                    checkpoint.save(run_dir, policy, optimizers, batches, progress_now, settings, average)
                    if stale_best:
                        checkpoint.remove_best(run_dir)
                        stale_best = False
    finally:
        source.close()
        policy.eval()
        if log_file is not None:
            log_file.close()
        if writer is not None:
            writer.close()
    return history


def make_optimizers(policy: Policy, lr: float) -> dict[str, torch.optim.Optimizer]:
    """The head's optimisers over the encoder's and its own parameters, each an Adam at `lr` times the head's
    scale (`Head.configure_optimizers`)."""
    def make_optimizer(parameters: list[torch.nn.Parameter], lr_scale: float = 1.0, **options) -> torch.optim.Optimizer:
        return torch.optim.Adam(parameters, lr=lr * lr_scale, **options)

    return policy.head.configure_optimizers(list(policy.encoder.parameters()), make_optimizer)


def _open_log(path: Path, history: list[dict[str, float]]) -> IO[str]:
    """The metrics log, holding `history` and open for appending a record at a time. It is written whole under a
    temporary name and renamed into place, which replaces a link planted there instead of writing through it, then
    opened without following links, so that one planted after the rename is refused."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, "".join(json.dumps(record) + "\n" for record in history))
    return os.fdopen(os.open(path, os.O_WRONLY | os.O_APPEND | getattr(os, "O_NOFOLLOW", 0)), "a")


def _diverged(step: int, metrics: dict[str, float], run_dir: Path | None) -> None:
    """Stop a run whose step went non-finite, saying what is left of it; the weights now are not saved."""
    values = ", ".join(f"{name} {metrics[name]}" for name in ("loss", "grad_norm") if name in metrics)
    kept = checkpoint.saved_step(run_dir) if run_dir is not None else None
    where = f"the last good checkpoint (step {kept}) is in {run_dir / checkpoint.LAST}" if kept else "no checkpoint was written"
    raise ValueError(
        f"training diverged at step {step} ({values}); {where}. Lower --lr, or look for extreme values in the dataset"
    )


def _check_weights(policy: Policy, step: int, run_dir: Path | None) -> None:
    """Refuse to keep weights that a step has made non-finite (see `_diverged`)."""
    if not all(torch.isfinite(p).all() for p in policy.parameters()):
        _diverged(step, {}, run_dir)


class _InMemory:
    """The training rows as tensors on the policy's device, with their targets (actions, or chunks of them) in the
    head's layout; fits the normalisation (and the bins) on them first. A policy with `n_obs_steps` H > 1 gets
    each row's window of H observations (B, H, ...), gathered per batch from the rows."""

    window = 1

    def __init__(self, policy: Policy, demos: Demonstrations, rows: np.ndarray | None, episode_index: np.ndarray | None):
        actions = torch.as_tensor(policy.action_spec.to_model(demos.actions), device=policy.device)
        previous = _previous_actions(policy, actions, episode_index)
        self.observations = policy.frame_tensors(demos.observations, previous)  # one row per observation, (N, ...)
        num_observations = len(next(iter(self.observations.values())))
        if len(actions) != num_observations:
            raise ValueError(f"demonstrations have {num_observations} observations but {len(actions)} actions")
        self.actions = chunking.training_targets(actions, episode_index, policy.chunk_size)  # (N, D) or (N, H, D)
        self.windows = _history_windows(policy, episode_index, len(actions))  # (N, H) rows, or None
        if rows is None:
            observations, targets = self.observations, self.actions
        else:
            index = torch.as_tensor(rows, device=self.actions.device)
            observations, targets = {key: value[index] for key, value in self.observations.items()}, self.actions[index]
        self.num_samples = len(targets)
        policy.fit_normalization(observations, targets)
        self.actions = policy.to_head(self.actions)  # once, not per batch: the bins are fitted now
        if self.windows is None:
            self.training = (self.observations, self.actions) if rows is None else self.rows(rows)
        else:  # the windows reach rows outside the training subset's numbering: keep the dataset's rows
            training_rows = np.arange(len(actions)) if rows is None else rows
            self.training_rows = torch.as_tensor(training_rows, device=policy.device)

    def rows(self, rows: np.ndarray) -> tuple[Batch, torch.Tensor]:
        """Observations (windows of them for `n_obs_steps` > 1) and targets of `rows` (dataset row numbers)."""
        index = torch.as_tensor(rows, device=self.actions.device)
        observed = index if self.windows is None else self.windows[index]  # (B,) or (B, H)
        return {key: value[observed] for key, value in self.observations.items()}, self.actions[index]

    def batches(self, sampler: GlobalBatches) -> Iterator[tuple[Batch, torch.Tensor]]:
        if self.windows is not None:
            for index in sampler:
                yield self.rows(self.training_rows[index.to(self.training_rows.device)])
            return
        observations, actions = self.training
        for index in sampler:
            index = index.to(actions.device)
            yield {key: value[index] for key, value in observations.items()}, actions[index]


def _previous_actions(policy: Policy, actions: torch.Tensor, episode_index: np.ndarray | None) -> torch.Tensor | None:
    """Each dataset row's previous actions in its episode, (N, K * (D + 1)), for a policy that reads them
    (`EncoderConfig.previous_actions`); None for one that does not."""
    if not (count := policy.config.encoder.previous_actions):
        return None
    if len(episode_index) != len(actions):  # given at all: `check_windows` refused a run without it
        raise ValueError(f"previous_actions {count} needs the episode of each of the {len(actions)} rows (episode_index); "
                         f"got {len(episode_index)} rows")
    return demonstrated_previous_actions(actions, episode_index, count)


def _history_windows(policy: Policy, episode_index: np.ndarray | None, num_rows: int) -> torch.Tensor | None:
    """(N, H) rows of each dataset row's observation window for a policy with `n_obs_steps` H > 1; None for H = 1."""
    if policy.n_obs_steps == 1:
        return None
    if episode_index is None or len(episode_index) != num_rows:
        found = "none" if episode_index is None else f"{len(episode_index)} rows"
        raise ValueError(f"n_obs_steps {policy.n_obs_steps} needs the episode of each of the {num_rows} rows (episode_index); got {found}")
    return torch.as_tensor(history_rows(episode_index, policy.n_obs_steps), device=policy.device)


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
        self.previous = _previous_actions(policy, actions, episode_index)  # (N, K * (D + 1)) or None, in memory
        if self.previous is not None:
            vectors[PREVIOUS_ACTIONS] = self.previous[self.training_rows.to(policy.device)]
        self.targets = chunking.training_targets(actions, episode_index, policy.chunk_size)  # (N, D) or (N, H, D)
        policy.fit_normalization(vectors, self.targets[self.training_rows.to(policy.device)])
        self.targets = policy.to_head(self.targets)  # once, not per batch: the bins are fitted now
        windows = _history_windows(policy, episode_index, len(demos))
        self.windows = None if windows is None else windows.cpu()

    def rows(self, rows: np.ndarray) -> tuple[Batch, torch.Tensor]:
        """Observations (read from the file; windows of them for `n_obs_steps` > 1) and targets of `rows` (dataset
        row numbers)."""
        index = torch.as_tensor(rows)
        observations, _ = self.demos[index if self.windows is None else self.windows[index].flatten()]
        previous = None if self.previous is None else self.previous[index.to(self.previous.device)]
        tensors = self.policy.frame_tensors(observations, previous)
        return self._as_windows(tensors, len(index)), self.targets[index.to(self.policy.device)]

    def batches(self, sampler: GlobalBatches) -> Iterator[tuple[Batch, torch.Tensor]]:
        to_read, to_target = itertools.tee(self.training_rows[index] for index in sampler)
        if self.windows is not None:  # each row's window, (B * H,) rows to read
            to_read = (self.windows[rows].flatten() for rows in to_read)
        policy = self.policy
        stream = streamed_batches(self.demos, policy.obs_spec, policy.action_spec, to_read, self.config, policy.device)
        try:
            for (observations, _), rows in zip(stream, to_target):
                if self.previous is not None:  # n_obs_steps 1: one row per sample
                    observations[PREVIOUS_ACTIONS] = self.previous[rows.to(policy.device)]
                yield self._as_windows(observations, len(rows)), self.targets[rows.to(policy.device)]
        finally:
            stream.close()

    def _as_windows(self, observations: Batch, batch: int) -> Batch:
        """(B * H, ...) frames read for B windows -> (B, H, ...); unchanged for `n_obs_steps` 1."""
        if self.windows is None:
            return observations
        return {key: value.reshape(batch, -1, *value.shape[1:]) for key, value in observations.items()}


def _fingerprint(demos: Demonstrations | StreamingDemonstrations, held_out: np.ndarray) -> dict[str, object]:
    """Enough of the data to tell a resumed run it is being fed another dataset (or another split)."""
    digest = hashlib.sha256(np.ascontiguousarray(demos.actions).tobytes())
    digest.update(np.ascontiguousarray(held_out).tobytes())
    return {"samples": len(demos), "actions_sha256": digest.hexdigest()}

"""The one training loop every method shares: sample a batch, let the head take its update step, log.

Methods differ only inside `Head.training_step` (a GAN owns two optimisers there); nothing here knows which
method it trains.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from stochact.data.demonstrations import Demonstrations
from stochact.policy import Policy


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
) -> list[dict[str, float]]:
    """Fit `policy` to `demos` with Adam; returns the logged metrics (also written as JSONL to `log_path`).

    Deterministic on CPU for a given seed. Normalisation statistics are recomputed from `demos` first. Gradients
    are clipped to `max_grad_norm` (None: no clipping), which keeps rare extreme batches from undoing training.
    """
    if max_grad_norm is not None and max_grad_norm <= 0:
        raise ValueError(f"max_grad_norm must be positive or None, got {max_grad_norm}")
    if steps < 1 or batch_size < 1 or lr <= 0 or log_every < 1:
        raise ValueError(f"need steps, batch_size, log_every >= 1 and lr > 0; got {steps}, {batch_size}, {log_every}, {lr}")
    if device is not None:
        policy.to(device)
    observations = policy.observation_tensors(demos.observations)
    raw_actions = torch.as_tensor(policy.action_spec.to_model(demos.actions), device=policy.device)
    num_observations = len(next(iter(observations.values())))
    if len(raw_actions) != num_observations:
        raise ValueError(f"demonstrations have {num_observations} observations but {len(raw_actions)} actions")
    policy.fit_normalization(observations, raw_actions)
    actions = policy.to_head(raw_actions)

    torch.manual_seed(seed)
    batches = torch.Generator().manual_seed(seed)
    optimizers = policy.head.configure_optimizers(policy, lr)
    log_file = None
    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        log_file = open(log_path, "w")
    writer = None
    if tensorboard_dir is not None:
        from torch.utils.tensorboard import SummaryWriter  # optional dependency: pip install tensorboard

        writer = SummaryWriter(str(tensorboard_dir))

    history: list[dict[str, float]] = []
    policy.train()
    start = time.perf_counter()
    try:
        bar = tqdm(range(steps), desc=f"train {policy.method}", disable=not progress, leave=False)
        for step in bar:
            index = torch.randint(len(actions), (batch_size,), generator=batches).to(policy.device)
            batch = {key: value[index] for key, value in observations.items()}
            metrics = policy.head.training_step(
                policy, batch, actions[index], optimizers, step / steps, max_grad_norm=max_grad_norm
            )
            if step % log_every == 0 or step == steps - 1:
                elapsed = time.perf_counter() - start
                record = {"step": step, **metrics, "samples_per_s": (step + 1) * batch_size / max(elapsed, 1e-9)}
                history.append(record)
                bar.set_postfix(loss=f"{metrics['loss']:.4f}")
                if log_file is not None:
                    log_file.write(json.dumps(record) + "\n")
                    log_file.flush()
                if writer is not None:
                    for name, value in record.items():
                        if name != "step":
                            writer.add_scalar(f"train/{name}", value, step)
    finally:
        policy.eval()
        if log_file is not None:
            log_file.close()
        if writer is not None:
            writer.close()
    return history

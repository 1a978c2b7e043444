"""Action chunking (ACT, Zhao et al. 2023; Diffusion Policy, Chi et al. 2023): predict the next H actions from one
observation and execute several of them before looking again.

A chunk is one action to the head: the policy repeats the per-step head layout H times
(`stochact.model.spaces.ActionSpec.repeated`), so every head models the H x D dimensions jointly with the machinery it
already has (the autoregressive head, for instance, generates all H x D dimensions in order) and no head knows about
chunks. This module holds the rest: the config, the training targets (each sample's next H actions, from the
episode boundaries) and `ChunkActor`, which keeps each env slot's pending actions between steps.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from stochact.model.history import ObservationHistory, episode_bounds
from stochact.model.previous_actions import PreviousActions
from stochact.model.recurrent import CarriedContext
from stochact.model.spaces import ActionSpec, Observation


class ChunkedPolicy(Protocol):
    """What `ChunkActor` needs of the policy it runs (`stochact.model.policy.Policy` is one): its settings, its encoder
    and head, and its stateless draws."""

    config: Any
    action_spec: ActionSpec
    encoder: nn.Module
    head: nn.Module

    @property
    def n_obs_steps(self) -> int: ...

    @property
    def keeps_episode_latent(self) -> bool: ...

    def frame_tensors(self, observations: Observation, previous: Any = None) -> dict[str | None, torch.Tensor]: ...

    def to_model_chunks(self, values: torch.Tensor) -> np.ndarray: ...

    def sample(self, observations: Observation, generator: torch.Generator | None = None) -> np.ndarray: ...

    def draw_chunks(
        self, observations: Observation, generator: torch.Generator | None = None, latent: torch.Tensor | None = None,
        previous: Any = None,
    ) -> np.ndarray: ...

    def draw_latent(self, observations: Observation, generator: torch.Generator | None = None) -> torch.Tensor: ...


@dataclass
class ChunkConfig:
    """How many actions the policy predicts per observation, and how they are executed."""

    chunk_size: int = 1
    """H: actions predicted per observation. 1 (the default) is the plain one-step policy."""
    execute_steps: int | None = None
    """k: actions executed from each chunk before the next one is drawn, in [1, H]. None: all H (k = H), or 1 with
    `temporal_ensemble`, as ACT does."""
    temporal_ensemble: float | None = None
    """m of ACT's temporal ensemble: the action executed at step t combines every chunk drawn in the last H steps
    that covers t, with weights w_i = exp(-m * i), i = 0 for the oldest chunk. m > 0 trusts older chunks more
    (ACT uses 0.01), m = 0 averages, m < 0 trusts the newest. Continuous dimensions take the weighted mean,
    categorical ones the weighted vote (ties: the lowest category). None: no ensembling, each chunk's own actions."""

    def __post_init__(self) -> None:
        if not _is_whole(self.chunk_size) or not 1 <= self.chunk_size <= 1024:
            raise ValueError(f"chunk_size must be in [1, 1024], a whole number, got {self.chunk_size!r}")
        self.chunk_size = int(self.chunk_size)
        if self.execute_steps is not None:
            if not _is_whole(self.execute_steps) or not 1 <= self.execute_steps <= self.chunk_size:
                raise ValueError(
                    f"execute_steps must be None or in [1, chunk_size={self.chunk_size}], a whole number, got "
                    f"{self.execute_steps!r}"
                )
            self.execute_steps = int(self.execute_steps)
        if self.temporal_ensemble is not None:
            if not isinstance(self.temporal_ensemble, (int, float)) or not math.isfinite(self.temporal_ensemble):
                raise ValueError(f"temporal_ensemble must be a finite weight decay m or None, got {self.temporal_ensemble}")
            if self.chunk_size == 1:
                raise ValueError("temporal_ensemble needs chunk_size > 1 (one-step chunks never overlap)")

    @property
    def steps_per_chunk(self) -> int:
        """k, with the default resolved: steps between two chunk draws of one env slot."""
        if self.execute_steps is not None:
            return self.execute_steps
        return 1 if self.temporal_ensemble is not None else self.chunk_size


def _is_whole(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def chunk_rows(episode_index: np.ndarray, chunk_size: int) -> np.ndarray:
    """(N, H) dataset rows of each sample's chunk: sample t's chunk is rows t .. t + H - 1 of its own episode, the
    episode's last row repeated where the episode ends first (its robot holds the last command, as ACT pads).

    `episode_index` gives each row's episode (`DatasetInfo.episode_index()`); each episode's rows must be
    consecutive and in time order, as every stochact dataset stores them.
    """
    _, last_row = episode_bounds(episode_index)
    rows = np.arange(len(last_row))[:, None] + np.arange(chunk_size)  # (N, H)
    return np.minimum(rows, last_row[:, None])


def training_targets(actions: torch.Tensor, episode_index: np.ndarray | None, chunk_size: int) -> torch.Tensor:
    """What the head learns to predict for each row, from the model-layout actions (N, D): the actions themselves
    for chunk_size 1, else each row's chunk (N, H, D) (`chunk_rows`), built once before training."""
    if chunk_size == 1:
        return actions
    if episode_index is None:
        raise ValueError(f"chunk_size {chunk_size} needs episode boundaries: pass episode_index (DatasetInfo.episode_index())")
    if len(episode_index) != len(actions):
        raise ValueError(f"episode_index has {len(episode_index)} rows but the demonstrations have {len(actions)}")
    return actions[torch.as_tensor(chunk_rows(episode_index, chunk_size), device=actions.device)]


class ChunkActor:
    """Acts in `num_envs` env slots at once, each slot executing its own chunks.

    A slot draws a fresh chunk when it has executed `steps_per_chunk` actions of its last one (or was just reset);
    only those slots' observations go to the policy, in one batch. With temporal ensembling each slot keeps the
    chunks drawn in its last H steps and executes their weighted combination (`ChunkConfig.temporal_ensemble`).
    For chunk_size 1 every slot draws every step, so the actions are exactly `policy.sample`'s. A policy that reads
    H > 1 observations (`EncoderConfig.n_obs_steps`) gets each slot's last H (`stochact.model.history`), kept every step
    whether or not the slot draws. A head that keeps one latent per episode (`Policy.keeps_episode_latent`) gets
    each slot's, drawn at the slot's first step after a reset. A recurrent encoder (`EncoderConfig.recurrent`)
    carries each slot's hidden states from step to step instead (`stochact.model.recurrent.CarriedContext`),
    restarted at the slot's reset. A policy that reads its previous actions (`EncoderConfig.previous_actions`) gets
    the ones each slot executed since its reset (`stochact.model.previous_actions`).
    """

    def __init__(self, policy: ChunkedPolicy, num_envs: int):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.policy = policy
        self.config = policy.config.chunking
        self.num_envs = num_envs
        self._categorical = policy.action_spec.categorical_mask
        self._chunks: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(num_envs)]  # per slot: (age, (H, D))
        # A recurrent encoder carries its own state per slot (`stochact.model.recurrent`); history keeps windows.
        recurrent = policy.encoder.context is not None
        self._context = CarriedContext(policy.encoder, num_envs) if recurrent else None
        self._history = ObservationHistory(policy.n_obs_steps, num_envs) if policy.n_obs_steps > 1 and not recurrent else None
        # A head that keeps one latent per episode (`Policy.keeps_episode_latent`) draws it at each slot's first step.
        self._latents: list[torch.Tensor | None] | None = [None] * num_envs if policy.keeps_episode_latent else None
        previous = policy.config.encoder.previous_actions
        self._previous = PreviousActions(previous, len(policy.action_spec), num_envs) if previous else None

    def reset(self, slot: int) -> None:
        """Forget `slot`'s pending actions and observations: its env starts a new episode, so its next `act` draws a
        fresh chunk from that episode's first observation."""
        self._chunks[slot] = []
        if self._context is not None:
            self._context.reset(slot)
        if self._history is not None:
            self._history.reset(slot)
        if self._latents is not None:
            self._latents[slot] = None
        if self._previous is not None:
            self._previous.reset(slot)

    def act(self, observations: Observation, generator: torch.Generator | None = None) -> np.ndarray:
        """One action per slot for the batch of `num_envs` observations, in the action space's dtype and layout."""
        if (size := _batch_size(observations)) != self.num_envs:
            raise ValueError(f"the actor acts in {self.num_envs} env slots but got {size} observations")
        if self._context is not None:  # every slot's state steps, whether or not the slot draws
            inputs: Any = self._context.features(self.policy.frame_tensors(observations))  # (num_envs, F)
        elif self._history is not None:
            inputs = self._history.push(observations)  # (num_envs, H, *obs)
        else:
            inputs = observations
        every = self.config.steps_per_chunk
        due = [slot for slot, chunks in enumerate(self._chunks) if not chunks or chunks[-1][0] >= every]
        if due:
            drawn = self._draw(inputs if len(due) == self.num_envs else _rows(inputs, due), due, generator)
            for slot, chunk in zip(due, drawn):
                kept = self._live(slot) if self.config.temporal_ensemble is not None else []
                self._chunks[slot] = [*kept, (0, chunk)]
        actions = np.stack([self._action(self._live(slot)) for slot in range(self.num_envs)])  # (num_envs, D)
        if self._previous is not None:
            self._previous.record(actions)
        self._chunks = [[(age + 1, chunk) for age, chunk in chunks] for chunks in self._chunks]
        return self.policy.action_spec.from_model(actions)

    @torch.inference_mode()
    def _draw(self, inputs: Any, due: list[int], generator: torch.Generator | None) -> np.ndarray:
        """Chunks (len(due), H, D), model layout, for slots `due` from their observations (windows of them), or from
        their features when a recurrent encoder's state is carried: those go to the head directly, as encoding the
        observations again would start the GRU afresh."""
        policy, latent = self.policy, None
        if self._latents is not None:
            fresh = [i for i, slot in enumerate(due) if self._latents[slot] is None]
            if fresh:
                draw_latent = policy.draw_latent if self._context is None else policy.head.draw_latent
                for i, drawn in zip(fresh, draw_latent(_rows(inputs, fresh), generator)):
                    self._latents[due[i]] = drawn
            latent = torch.stack([self._latents[slot] for slot in due])
        extra = {} if latent is None else {"latent": latent}  # only the heads that keep a latent take one
        if self._previous is not None:
            extra["previous"] = self._previous.inputs(due)
        if self._context is None:
            return policy.draw_chunks(inputs, generator, **extra)
        return policy.to_model_chunks(policy.head.sample(inputs, generator, **extra))

    def _live(self, slot: int) -> list[tuple[int, np.ndarray]]:
        """`slot`'s chunks that still cover the current step (age < H), oldest first."""
        return [(age, chunk) for age, chunk in self._chunks[slot] if age < self.config.chunk_size]

    def _action(self, chunks: list[tuple[int, np.ndarray]]) -> np.ndarray:
        """The model-layout action (D,) a slot executes now from its live chunks (oldest first)."""
        if self.config.temporal_ensemble is None:
            age, chunk = chunks[-1]
            return chunk[age]
        predictions = np.stack([chunk[age] for age, chunk in chunks])  # (n, D), oldest first
        weights = np.exp(-self.config.temporal_ensemble * np.arange(len(chunks)))  # w_i, i = 0 the oldest
        action = weights @ predictions / weights.sum()
        for d in np.flatnonzero(self._categorical):
            votes = np.bincount(predictions[:, d].astype(np.int64), weights=weights)
            action[d] = np.argmax(votes)  # the lowest category among ties
        return action


def _batch_size(observations: Any) -> int:
    return len(next(iter(observations.values()))) if isinstance(observations, dict) else len(observations)


def _rows(observations: Any, rows: list[int]) -> Any:
    """The observations (or features) of env slots `rows`, from a batch (array, tensor or dict of arrays)."""
    if isinstance(observations, torch.Tensor):
        return observations[torch.as_tensor(rows, device=observations.device)]
    if isinstance(observations, dict):
        return {key: np.asarray(value)[rows] for key, value in observations.items()}
    return np.asarray(observations)[rows]

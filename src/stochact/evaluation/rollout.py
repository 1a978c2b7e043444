"""A policy's evaluation episodes in Gymnasium vector envs, each seeded and counted exactly once.

Autoreset is disabled: every env slot is reset explicitly with the next episode's seed (seed + i), so the
evaluated seeds are exactly seed, ..., seed + episodes - 1 whatever the number of workers, and each episode
is recorded from its final step's info before the slot is reset. The policy is called once per step on the
whole batch, through its `actor` where it has one (a `stochact.Policy` does: it executes action chunks, and each
slot's pending actions are dropped when the slot resets). (Its random draws depend on the batch layout, so results
are reproducible for a fixed `num_envs`, not across different ones.) Workers are started with "spawn" (a forked MuJoCo GL context or
torch thread pool is unsafe), so a script that evaluates with more than one env needs Python's
`if __name__ == "__main__":` guard.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv
from tqdm import tqdm

from stochact.data.collect import env_action
from stochact.evaluation.success import JUDGEMENT_KEY, NOT_REPORTED, failure_reason


class SamplingPolicy(Protocol):
    """What evaluation needs from a policy (`stochact.make_policy` / `load_policy` return one). A policy may also
    have `actor(num_envs)`, returning an `Actor` that rollouts act through."""

    observation_space: spaces.Space
    action_space: spaces.Space

    def sample(self, observations: Any, generator: torch.Generator | None = None) -> np.ndarray: ...


class Actor(Protocol):
    """Acts in a batch of env slots across steps (`stochact.model.chunking.ChunkActor`)."""

    def act(self, observations: Any, generator: torch.Generator | None = None) -> np.ndarray: ...

    def reset(self, slot: int) -> None: ...


class _StatelessActor:
    """The `Actor` of a policy without one: a fresh `sample` every step."""

    def __init__(self, policy: SamplingPolicy):
        self.act = policy.sample

    def reset(self, slot: int) -> None:
        pass


def make_actor(policy: SamplingPolicy, num_envs: int) -> Actor:
    """`policy.actor(num_envs)` where the policy has one, else one that samples every step."""
    actor = getattr(policy, "actor", None)
    return actor(num_envs) if actor is not None else _StatelessActor(policy)


@dataclass
class EpisodeRecord:
    """One evaluation episode."""

    episode: int
    seed: int
    success: bool | None
    """None when the env reported no success signal (see `stochact.evaluation.success`)."""
    steps: int
    duration_s: float | None
    """steps x the env's dt; None for an env without dt."""
    mode: str | None
    failure: str | None
    """None unless the episode failed; else "timeout" on truncation, else the env's info["failure"]
    (or "terminated_without_success")."""
    path: list[list[float]] | None = None
    """Positions along the episode (info["position"], else obs["ee_pos"]), when the task exposes them."""
    success_step: int | None = None
    """The step from which the counted success holds (`stochact.evaluation.success.Judgement`); None without success."""
    episode_return: float | None = None
    """Sum of the episode's rewards."""
    mode_switches: int | None = None
    """How often the env's per-step mode changed in the episode (info["mode_switches"] at its end); None where the
    env reports none."""


def run_episodes(
    policy: SamplingPolicy,
    make_env: Callable[[], gymnasium.Env],
    episodes: int,
    seed: int,
    num_envs: int,
    dt: float | None,
    progress_label: str | None = None,
) -> tuple[list[EpisodeRecord], set[str]]:
    """Roll `policy` out for `episodes` episodes of envs built by `make_env` (wrapped in `JudgeSuccess`,
    picklable for the workers); returns the records and the success conventions that judged them.
    `progress_label` names a progress bar (none without)."""
    envs = _make_vector_env(make_env, num_envs)
    generator = torch.Generator().manual_seed(seed)
    actor = make_actor(policy, num_envs)
    records: list[EpisodeRecord | None] = [None] * episodes
    sources: set[str] = set()
    slot_episode = list(range(num_envs))  # episode id each slot is running; -1 once the slot is idle
    next_episode = num_envs
    steps = np.zeros(num_envs, dtype=np.int64)
    returns = np.zeros(num_envs, dtype=np.float64)
    try:
        obs, infos = envs.reset(seed=[seed + i for i in range(num_envs)])
        paths = [[p] if (p := _position(infos, obs, j)) is not None else [] for j in range(num_envs)]
        with tqdm(total=episodes, desc=progress_label, unit="ep", disable=progress_label is None) as bar:
            while next_episode < episodes or any(e >= 0 for e in slot_episode):
                actions = actor.act(obs, generator=generator)
                obs, rewards, terminated, truncated, infos = envs.step(_vector_actions(actions, envs.single_action_space))
                steps += 1
                returns += rewards
                done = np.logical_or(terminated, truncated)
                for j in range(num_envs):
                    if slot_episode[j] < 0:
                        continue
                    if (p := _position(infos, obs, j)) is not None:
                        paths[j].append(p)
                    if not done[j]:
                        continue
                    judgement = _info_at(infos, JUDGEMENT_KEY, j, NOT_REPORTED)
                    if judgement.source is not None:
                        sources.add(judgement.source)
                    episode = slot_episode[j]
                    records[episode] = EpisodeRecord(
                        episode=episode,
                        seed=seed + episode,
                        success=judgement.success,
                        steps=int(steps[j]),
                        duration_s=None if dt is None else round(float(steps[j]) * dt, 6),
                        mode=_info_at(infos, "mode", j),
                        failure=failure_reason(
                            judgement.success, bool(terminated[j]), bool(truncated[j]), _info_at(infos, "failure", j)
                        ),
                        path=paths[j] or None,
                        success_step=judgement.success_step,
                        episode_return=round(float(returns[j]), 6),
                        mode_switches=_info_at(infos, "mode_switches", j),
                    )
                    bar.update(1)
                    slot_episode[j] = next_episode if next_episode < episodes else -1
                    next_episode += slot_episode[j] >= 0
                if done.any():
                    # Finished slots start their next episode; idle slots restart unseeded and are ignored.
                    reset_seeds = [seed + slot_episode[j] if done[j] and slot_episode[j] >= 0 else None
                                   for j in range(num_envs)]
                    obs, reset_infos = envs.reset(seed=reset_seeds, options={"reset_mask": done})
                    for j in np.flatnonzero(done):
                        actor.reset(j)
                        steps[j] = 0
                        returns[j] = 0.0
                        p = _position(reset_infos, obs, j)
                        paths[j] = [p] if p is not None else []
    finally:
        envs.close()
    assert all(r is not None for r in records), "every episode is recorded exactly once"
    return records, sources  # type: ignore[return-value]


def _make_vector_env(make_env: Callable[[], gymnasium.Env], num_envs: int) -> gymnasium.vector.VectorEnv:
    env_fns = [make_env] * num_envs
    if num_envs == 1:
        return SyncVectorEnv(env_fns, autoreset_mode=AutoresetMode.DISABLED)
    # spawn, not fork: the parent may hold a MuJoCo GL context or torch threads, neither survives a fork.
    return AsyncVectorEnv(env_fns, context="spawn", autoreset_mode=AutoresetMode.DISABLED)


def _vector_actions(actions: np.ndarray, space: spaces.Space) -> Any:
    """Policy output (B, D) -> the batched action a vector env over `space` steps with."""
    if isinstance(space, spaces.Discrete):
        return actions.reshape(len(actions)).astype(space.dtype)
    if isinstance(space, spaces.Tuple):
        rows = [env_action(row, space) for row in actions]
        return tuple(np.stack([row[i] for row in rows]) for i in range(len(space.spaces)))
    return actions


def _info_at(infos: dict[str, Any], key: str, index: int, default: Any = None) -> Any:
    """Env `index`'s value of `key` in a vector env's batched info dict."""
    if key in infos and infos.get(f"_{key}", np.ones(index + 1, bool))[index]:
        value = infos[key][index]
        return value.item() if isinstance(value, np.generic) else value
    return default


def _position(infos: dict[str, Any], obs: Any, index: int) -> list[float] | None:
    position = _info_at(infos, "position", index)
    if position is None and isinstance(obs, dict) and "ee_pos" in obs:
        position = obs["ee_pos"][index]
    return None if position is None else [round(float(x), 4) for x in np.ravel(position)]

"""Record a task's scripted demonstrator into a dataset file (`stochact collect`)."""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import gymnasium
import numpy as np
from tqdm import tqdm

from stochact.data.hdf5 import DemoWriter
from stochact.envs.trust import make_env, module_of
from stochact.experts import make_expert
from stochact.experts.base import Expert
from stochact.model.spaces import ActionSpec
from stochact.evaluation.success import JudgeSuccess, SuccessConfig, judgement_in

_EXPERT_STREAM = 0x5EED_E4
"""Mixed into each episode seed for the demonstrator's generator, so it never shares the env's stream."""


def expert_seed(episode_seed: int) -> int:
    """The demonstrator's seed for an episode: derived from the episode seed on a stream of its own."""
    return int(np.random.SeedSequence([episode_seed, _EXPERT_STREAM]).generate_state(1)[0])


@dataclass
class CollectSummary:
    """What a collection run wrote."""

    path: Path
    episodes: int
    samples: int
    successes: int
    attempts: int
    """Episodes run, including failed ones discarded by `require_success`."""
    modes: dict[str, int] = field(default_factory=dict)


def collect(
    task: str,
    episodes: int,
    seed: int = 0,
    out: str | os.PathLike = "demos.hdf5",
    env_kwargs: Mapping[str, Any] | None = None,
    progress: bool = True,
    *,
    require_success: bool = False,
    max_attempts: int | None = None,
    success: SuccessConfig = SuccessConfig(),
    expert_fn: Callable[[gymnasium.Env, int | None], Expert] = make_expert,
    expert_options: Mapping[str, Any] | None = None,
) -> CollectSummary:
    """Run `task`'s demonstrator for `episodes` episodes and write them to `out` (robomimic HDF5).

    Episode i is reset with seed `seed + i` and its demonstrator seeded from that (see `expert_seed`), so
    each stored episode is reproducible from its `seed` attribute alone. Each episode is flushed as it
    finishes: an interrupted run keeps every finished episode. With `require_success`, failed episodes
    are skipped (their seeds are used up) until `episodes` successes, at most `max_attempts`
    (default 10 × episodes) episodes in all. Success is judged as `stochact eval` judges it (`success`
    names the signal where the env's is not a built-in convention). `expert_fn` builds the demonstrator (a task outside stochact
    brings its own); `expert_options` override its settings (`Expert.configure`) and are stored in the file's env_args.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    max_attempts = 10 * episodes if max_attempts is None else max_attempts
    if max_attempts < episodes:
        raise ValueError(f"max_attempts ({max_attempts}) must be >= episodes ({episodes})")
    env_kwargs = dict(env_kwargs or {})
    options = dict(expert_options or {})
    build = (lambda env, seed: expert_fn(env, seed).configure(options)) if options else expert_fn
    # The task is the caller's own choice, not a name read from a file: its module is trusted.
    env = JudgeSuccess(make_env(task, env_kwargs, trusted_modules=[module_of(task) or ""]), success)
    build(env, None)  # an unknown task or setting fails here, before `out` is touched
    successes = samples = attempts = 0
    modes: Counter[str] = Counter()
    try:
        with (
            DemoWriter(
                out, task, env_kwargs, "scripted", observation_space=env.observation_space, action_space=env.action_space,
                expert_options=options,
            ) as writer,
            tqdm(total=episodes, desc=f"collect {task}", unit="ep", disable=not progress) as bar,
        ):
            while writer.num_episodes < episodes:
                if attempts == max_attempts:
                    raise ValueError(
                        f"the {task} demonstrator succeeded in only {writer.num_episodes} of {attempts} episodes; "
                        f"wanted {episodes} successes (raise max_attempts or drop require_success)"
                    )
                episode_seed = seed + attempts
                attempts += 1
                observations, actions, rewards, info, final = run_expert_episode(env, episode_seed, build)
                judged = judgement_in(info).success
                if require_success and judged is None:
                    raise ValueError(
                        f"{task} reports no success signal, so require_success cannot tell which episodes to keep; "
                        "name one with a success key or reward threshold"
                    )
                success = bool(judged)
                if require_success and not success:
                    continue
                mode = info.get("mode")
                writer.add_episode(
                    observations, actions, rewards, seed=episode_seed, mode=mode, success=success, final_observation=final
                )
                successes += success
                samples += len(actions)
                modes[str(mode)] += 1
                bar.update(1)
                bar.set_postfix(success=f"{successes}/{writer.num_episodes}")
    finally:
        env.close()
    return CollectSummary(Path(out), episodes, samples, successes, attempts, dict(modes))


def env_action(action: np.ndarray, space: gymnasium.spaces.Space):
    """One flat action (D,) -> what `space`'s env `step` takes: a scalar for Discrete, a tuple for Tuple."""
    if isinstance(space, gymnasium.spaces.Discrete):
        return space.dtype.type(action[0])
    return ActionSpec(space).unflatten(action)


def _copy_observation(obs):
    """A copy: an env may hand out the same buffer every step."""
    return {k: np.array(v) for k, v in obs.items()} if isinstance(obs, dict) else np.array(obs)


def run_expert_episode(
    env: gymnasium.Env,
    episode_seed: int,
    expert_fn: Callable[[gymnasium.Env, int | None], Expert] = make_expert,
):
    """One demonstrator episode: (observations before each action, actions (T, D), rewards (T,), final info,
    the observation after the last action).

    The info's "mode" is the env's, or else the mode the demonstrator chose (`Expert.mode`)."""
    obs, info = env.reset(seed=episode_seed)
    expert = expert_fn(env, expert_seed(episode_seed))
    expert.reset()
    observations, actions, rewards = [], [], []
    while True:
        action = np.asarray(expert.act()).reshape(-1)  # (D,)
        observations.append(_copy_observation(obs))
        actions.append(action)
        obs, reward, terminated, truncated, info = env.step(env_action(action, env.action_space))
        rewards.append(float(reward))
        if terminated or truncated:
            if info.get("mode") is None and expert.mode is not None:  # an env that cannot tell the mode
                info = {**info, "mode": expert.mode}
            return observations, np.stack(actions).reshape(len(actions), -1), np.asarray(rewards), info, _copy_observation(obs)

"""Whether an episode succeeded, read the way the task's own family reports it, and what happened if not.

Tasks outside stochact say "success" in different ways, and reading only one of them silently scores every
other family 0%. Unless the user names the signal (`SuccessConfig`), the episode is judged by the first of
these that the env reported during it:

1. `info["is_success"]` (Gymnasium-Robotics goal envs such as Fetch, stable-baselines3, stochact's tasks):
   the final step's value, as HER-style evaluations count it.
2. `info["success"]` (Gymnasium-Robotics mazes, Meta-World): success at any step, as Meta-World's
   evaluations count it; the mazes end the episode there with `continuing_task=False`.
3. `env.unwrapped.is_success()["task"]` (robomimic's env wrappers): success at any step, as robomimic's
   rollouts count it.

A user-named `info[key]` is read like `is_success` (the final step's value); a reward threshold counts an
episode that reached it at any step. Values may be booleans or numbers (non-zero is success).

`JudgeSuccess` wraps an env and adds the episode's `Judgement` so far to every step's info, so a vector
env's workers judge their own episodes and the final step's info carries the verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, SupportsFloat

import gymnasium
import numpy as np

JUDGEMENT_KEY = "stochact_success"
"""The info key under which `JudgeSuccess` reports its `Judgement`."""

TIMEOUT = "timeout"
"""Failure reason of an unsuccessful episode cut by a time limit (truncated)."""
ENDED_WITHOUT_SUCCESS = "terminated_without_success"
"""Failure reason of an episode the env ended without reporting success or a reason (`info["failure"]`)."""


@dataclass(frozen=True)
class SuccessConfig:
    """How to judge success when the env's own convention is not one of the built-in ones."""

    key: str | None = None
    """Read success from the final step's `info[key]` instead of the built-in conventions."""
    reward_threshold: float | None = None
    """Count an episode as successful once a step's reward is >= this, instead of the built-in conventions."""

    def __post_init__(self):
        if self.key is not None and self.reward_threshold is not None:
            raise ValueError("give a success key or a success reward threshold, not both")
        if self.key is not None and not self.key:
            raise ValueError("the success key must be a non-empty info key")
        if self.reward_threshold is not None and not math.isfinite(self.reward_threshold):
            raise ValueError(f"the success reward threshold must be a finite number, got {self.reward_threshold}")


@dataclass(frozen=True)
class Convention:
    """One way an env reports success at a step."""

    name: str
    """How eval.json and the summary name it, e.g. "info['success']"."""
    read: Callable[[gymnasium.Env, Mapping[str, Any], SupportsFloat], Any]
    """(env, step info, reward) -> the raw reported value, None where this step reports nothing."""
    any_step: bool
    """True: success at any step counts; False: only the final step's value does."""


def _info_key(key: str) -> Callable[[gymnasium.Env, Mapping[str, Any], SupportsFloat], Any]:
    return lambda env, info, reward: info.get(key)


def _robomimic_task(env: gymnasium.Env, info: Mapping[str, Any], reward: SupportsFloat) -> Any:
    is_success = getattr(env.unwrapped, "is_success", None)
    if not callable(is_success):
        return None
    report = is_success()
    return report.get("task") if isinstance(report, Mapping) else None


BUILTIN_CONVENTIONS = (
    Convention("info['is_success']", _info_key("is_success"), any_step=False),
    Convention("info['success']", _info_key("success"), any_step=True),
    Convention("env.is_success()['task']", _robomimic_task, any_step=True),
)


def conventions(config: SuccessConfig) -> tuple[Convention, ...]:
    """The conventions tried, in order: the user's one if `config` names one, else the built-in ones."""
    if config.key is not None:
        return (Convention(f"info[{config.key!r}]", _info_key(config.key), any_step=False),)
    if config.reward_threshold is not None:
        threshold = config.reward_threshold
        return (Convention(f"reward >= {threshold:g}", lambda env, info, reward: float(reward) >= threshold, True),)
    return BUILTIN_CONVENTIONS


def as_success(value: Any, name: str) -> bool | None:
    """A reported success value as a boolean (None stays None: nothing reported)."""
    if value is None:
        return None
    array = np.asarray(value)
    if array.size != 1 or not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
        raise ValueError(f"{name} is {value!r}; expected a boolean or a number")
    number = float(array.reshape(()))
    if math.isnan(number):
        raise ValueError(f"{name} is NaN; expected a boolean or a number")
    return number != 0


@dataclass(frozen=True)
class Judgement:
    """An episode's success as judged so far."""

    success: bool | None
    """None while the env has reported none of the conventions tried."""
    success_step: int | None
    """The step (1 = the first) from which the counted success holds: the first successful step for
    any-step conventions, the start of the final run of successful steps for final-step ones."""
    source: str | None
    """The convention that judged it (`Convention.name`)."""


NOT_REPORTED = Judgement(success=None, success_step=None, source=None)


class _Tracker:
    """One convention's running judgement of an episode."""

    def __init__(self, convention: Convention):
        self.convention = convention
        self.reported = False
        self.success_step: int | None = None

    def update(self, step: int, value: Any) -> None:
        now = as_success(value, self.convention.name)
        self.reported |= now is not None
        if self.convention.any_step:
            if now and self.success_step is None:
                self.success_step = step
        else:
            self.success_step = (self.success_step or step) if now else None


class JudgeSuccess(gymnasium.Wrapper):
    """Adds the episode's `Judgement` so far to every step's info under `JUDGEMENT_KEY`.

    The first convention (in order) that the env reported during the episode decides: an env that reports
    a later convention at every step and an earlier one only at its last is still judged by the earlier
    one, and a later one is not consulted once an earlier one has reported. With a user-named key, an
    episode that ends without it is an error.
    """

    def __init__(self, env: gymnasium.Env, config: SuccessConfig = SuccessConfig()):
        super().__init__(env)
        self.config = config
        self._conventions = conventions(config)
        self._trackers: list[_Tracker] = []
        self._steps = 0

    def reset(self, **kwargs):
        self._trackers = [_Tracker(c) for c in self._conventions]
        self._steps = 0
        return super().reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._steps += 1
        for tracker in self._trackers:
            tracker.update(self._steps, tracker.convention.read(self.env, info, reward))
            if tracker.reported:
                break  # it decides the episode: the later conventions are not needed
        judgement = self.judgement()
        if self.config.key is not None and judgement.success is None and (terminated or truncated):
            raise ValueError(
                f"success key {self.config.key!r}: the env never reported info[{self.config.key!r}] in an episode; "
                f"its info keys: {sorted(info)}"
            )
        return obs, reward, terminated, truncated, {**info, JUDGEMENT_KEY: judgement}

    def judgement(self) -> Judgement:
        """The current episode's judgement by the first convention the env has reported in it."""
        for tracker in self._trackers:
            if tracker.reported:
                success = tracker.success_step is not None
                return Judgement(success, tracker.success_step, tracker.convention.name)
        return NOT_REPORTED


def judgement_in(info: Mapping[str, Any]) -> Judgement:
    """The `Judgement` a `JudgeSuccess`-wrapped env put into a step's info."""
    return info.get(JUDGEMENT_KEY, NOT_REPORTED)


def failure_reason(success: bool | None, terminated: bool, truncated: bool, env_reason: str | None) -> str | None:
    """Why a finished episode failed, in the env's own terms where it gives them; None unless it failed.

    A successful episode (however it ended) and one whose success nobody reported are not failures.
    """
    if success is None or success:
        return None
    if truncated and not terminated:
        return TIMEOUT
    return str(env_reason) if env_reason else ENDED_WITHOUT_SUCCESS

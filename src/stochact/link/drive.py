"""Run a trained policy against a car over the link, at the task's 5 Hz, as the paper's car was driven."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from gymnasium import spaces

from stochact.link import LinkError
from stochact.link.remote_env import RemoteCarEnv
from stochact.evaluation.rollout import make_actor


@dataclasses.dataclass
class DriveReport:
    """What happened on the way: steps taken and the link's health as the driver saw it."""

    steps: int
    watchdog_stops: int
    """Stops the car's watchdog reported (gaps of over 0.5 s without a valid command); a stop whose
    flagged reply was lost goes uncounted."""
    link: dict[str, int]
    final_bits: list[int]


def check_policy_fits(policy, env: RemoteCarEnv) -> None:
    """The checkpoint must take the car's 8 sensor bits and give (left, right) PWM."""
    obs_ok = isinstance(policy.observation_space, spaces.Box) and policy.observation_space.shape == env.observation_space.shape
    act_ok = isinstance(policy.action_space, spaces.Box) and policy.action_space.shape == env.action_space.shape
    if not (obs_ok and act_ok):
        raise LinkError(
            f"checkpoint maps {policy.observation_space} -> {policy.action_space}, but the car gives "
            f"{env.observation_space} and takes {env.action_space}; train it on a car task"
        )


def drive(policy, env: RemoteCarEnv, steps: int | None = None,
          on_step: Callable[[int, np.ndarray, np.ndarray], None] | None = None) -> DriveReport:
    """Drive for `steps` control steps (None: until Ctrl-C). The motors are stopped on the way out.

    Sampled actions are clipped to [0, 1]: a continuous head can sample outside the PWM range, and the
    car can do nothing else with them.
    """
    if steps is not None and steps < 1:
        raise ValueError(f"steps must be >= 1 or None, got {steps}")
    check_policy_fits(policy, env)
    actor = make_actor(policy, 1)  # keeps a chunked policy's pending actions and a history policy's observations
    obs, _ = env.reset()
    taken = 0
    try:
        while steps is None or taken < steps:
            action = np.asarray(actor.act(obs[None]), dtype=np.float64)[0]
            action = np.clip(action, env.action_space.low, env.action_space.high)
            obs, _, _, _, _ = env.step(action)
            taken += 1
            if on_step is not None:
                on_step(taken, obs, action)
    finally:
        env.client.stop()
    link = dict(env.client.counters)
    return DriveReport(taken, link.get("watchdog_stops", 0), link, [int(b) for b in obs])

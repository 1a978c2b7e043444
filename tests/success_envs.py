"""A tiny corridor that reports success in any of the ecosystem's conventions, for tests of how evaluation
and collection judge success. Importable as `tests.success_envs:Corridor-v0` (8-step time limit) and
`tests.success_envs:EndlessCorridor-v0` (none).

The agent starts at 0 and the goal is cell GOAL. Actions Discrete(3): 0 stay, 1 forward, 2 back; stepping
back from 0 falls off and ends the episode (with info["failure"] = "fell" when `name_failure`). Reward 1 at
the goal, else 0. `signal` picks how success (being at the goal) is reported:

- "is_success": info["is_success"], a bool (Gymnasium-Robotics goal envs, stochact's tasks)
- "success": info["success"], a float (Meta-World; also in the reset info, like the mazes)
- "method": only `env.is_success()["task"]` (robomimic)
- "reached": info["reached"], a float32 (a key no convention knows; name it with a success key)
- "none": nothing (judge it by reward, or not at all)

`terminate_on_success` ends the episode at the goal; without it the episode goes on, and moving on leaves it.
"""

from __future__ import annotations

from typing import Literal

import gymnasium
import numpy as np
from gymnasium import spaces

import stochact

GOAL = 3
LIMIT = 8
Signal = Literal["is_success", "success", "method", "reached", "none"]


class Corridor(gymnasium.Env):
    def __init__(
        self,
        signal: Signal = "is_success",
        terminate_on_success: bool = True,
        name_failure: bool = False,
        dt: float | None = None,
    ):
        self.signal, self.terminate_on_success, self.name_failure = signal, terminate_on_success, name_failure
        if dt is not None:
            self.dt = dt
        self.observation_space = spaces.Box(0.0, 100.0, (1,), np.float32)
        self.action_space = spaces.Discrete(3)
        self.x = 0

    def _info(self, failure: str | None = None) -> dict:
        at_goal = self.x == GOAL
        info = {"failure": failure} if failure else {}
        if self.signal == "is_success":
            info["is_success"] = at_goal
        elif self.signal == "success":
            info["success"] = float(at_goal)
        elif self.signal == "reached":
            info["reached"] = np.float32(at_goal)
        return info

    def _obs(self) -> np.ndarray:
        return np.array([self.x], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0
        return self._obs(), self._info()

    def step(self, action):
        if action == 2 and self.x == 0:
            return self._obs(), 0.0, True, False, self._info("fell" if self.name_failure else None)
        self.x += {0: 0, 1: 1, 2: -1}[int(action)]
        at_goal = self.x == GOAL
        return self._obs(), float(at_goal), at_goal and self.terminate_on_success, False, self._info()


class RobomimicStyleCorridor(Corridor):
    """Reports success only through a method, as robomimic's env wrappers do."""

    def is_success(self) -> dict[str, bool]:
        return {"task": self.x == GOAL}


def make_corridor(signal: Signal = "is_success", **kwargs) -> Corridor:
    return (RobomimicStyleCorridor if signal == "method" else Corridor)(signal, **kwargs)


class CorridorPolicy:
    """Walks to `target` and stays there (the SamplingPolicy interface): GOAL reaches the goal and stays,
    a larger target walks through it, a negative one steps back and falls off."""

    method = "scripted"
    observation_space = spaces.Box(0.0, 100.0, (1,), np.float32)
    action_space = spaces.Discrete(3)

    def __init__(self, target: int = GOAL):
        self.target = target

    def sample(self, obs, generator=None) -> np.ndarray:
        x = np.asarray(obs)[:, 0]
        return np.where(x < self.target, 1, np.where(x > self.target, 2, 0)).reshape(-1, 1)


class CorridorExpert(stochact.Expert):
    """Always forward."""

    def action_distribution(self) -> dict[tuple, float]:
        return {(1,): 1.0}


def make_corridor_expert(env: gymnasium.Env, seed: int | None = None) -> CorridorExpert:
    return CorridorExpert(env, seed=seed)


if "Corridor-v0" not in gymnasium.registry:
    gymnasium.register("Corridor-v0", entry_point=make_corridor, max_episode_steps=LIMIT)
    gymnasium.register("EndlessCorridor-v0", entry_point=make_corridor)

"""Run a trained policy on an arm at its control rate (5 Hz), from the camera picture and the tool's state.

The same function drives the Dobot (`dobot:/dev/ttyUSB0` with a camera) and the simulated arm
(`mujoco:stochact/Reach-v0`), so a policy trained in simulation and one trained on real demonstrations take the
same command. The arm is stopped on the way out, whatever ends the run (the step budget, the task, Ctrl-C, an
error).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

from stochact.robots.env import ArmDriverEnv, make_arm_env
from stochact.evaluation.rollout import make_actor


@dataclasses.dataclass
class ArmDriveReport:
    """How a drive ended."""

    steps: int
    final_position_mm: list[float]
    """The tool's measured position after the last step."""
    success: bool | None
    """The task's verdict where the arm can judge (a simulated task); None on a real arm."""
    watchdog_stops: int


def check_policy_fits(policy, env: ArmDriverEnv) -> None:
    """The checkpoint must read what the arm gives (the image and the tool state) and give the arm's actions."""
    obs_space, act_space = policy.observation_space, policy.action_space
    fits_actions = isinstance(act_space, spaces.MultiDiscrete) and list(act_space.nvec) == [3, 3, 3, 2]
    missing = set(obs_space.spaces) - set(env.observation_space.spaces) if isinstance(obs_space, spaces.Dict) else None
    if not fits_actions or missing is None or missing:
        need = f"observation keys {sorted(missing)} the arm does not give" if missing else f"{obs_space}"
        raise ValueError(f"the checkpoint takes {need} and gives {act_space}; an arm gives image, ee_pos and gripper "
                         "and takes MultiDiscrete([3, 3, 3, 2]): train on an arm task from pixels (obs_mode image)")


def image_size_of(policy) -> int:
    """The picture side (px) the checkpoint was trained on."""
    return int(policy.observation_space["image"].shape[0])


def drive_arm(checkpoint: str | os.PathLike, arm_spec: str, camera: str | None = None, *, steps: int | None = None,
              env_options: dict[str, Any] | None = None,
              on_step: Callable[[int, dict[str, np.ndarray], np.ndarray], None] | None = None) -> ArmDriveReport:
    """Drive the arm `arm_spec` ("dobot:PORT" or "mujoco:TASK_ID") with the policy in `checkpoint` for `steps`
    control steps (None: until the task ends it or Ctrl-C). `env_options` go to `make_arm_env` (calibration,
    step_mm, DobotConfig fields); the picture is resized to the checkpoint's image size."""
    import stochact

    if steps is not None and steps < 1:
        raise ValueError(f"steps must be >= 1 or None, got {steps}")
    policy = stochact.load_policy(checkpoint)
    if not isinstance(policy.observation_space, spaces.Dict) or "image" not in policy.observation_space.spaces:
        raise ValueError(f"checkpoint {checkpoint} does not read a camera image (its observations: "
                         f"{policy.observation_space}); train it on an arm task with obs_mode image")
    options = dict(env_options or {})
    options.setdefault("first_frame", "first_image" in policy.observation_space.spaces)
    env = make_arm_env(arm_spec, camera, image_size=image_size_of(policy), **options)
    try:
        check_policy_fits(policy, env)
        actor = make_actor(policy, 1)
        obs, info = env.reset()
        actor.reset(0)
        taken, terminated = 0, False
        while (steps is None or taken < steps) and not terminated:
            action = np.asarray(actor.act({key: value[None] for key, value in obs.items()}))[0]
            obs, _, terminated, _, info = env.step(action)
            taken += 1
            if on_step is not None:
                on_step(taken, obs, action)
        position = env.driver.state().position
    finally:
        env.close()
    return ArmDriveReport(taken, [float(v) for v in position], info["is_success"], int(info["watchdog_stops"]))

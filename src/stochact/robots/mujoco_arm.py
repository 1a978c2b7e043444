"""The simulated tasks' arm behind the driver interface, so teleop and deployment code runs on it unchanged.

`MujocoArm` owns one arm task (`stochact/Reach-v0`, ...) and turns each control step's commands back into that
task's own `step(action)`: the physics, observations and success test are the task's, untouched, so a rollout
through the driver is the rollout the reproduction scores. The task's tool moves on a 10 mm grid, so targets must
lie on it, at most one grid step from the last.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from stochact.envs.arm.base import STEP, ArmEnv
from stochact.robots import RobotError
from stochact.robots.camera import Camera
from stochact.robots.driver import ArmDriver, Workspace

GRID_MM = STEP * 1000.0


class MujocoArm(ArmDriver):
    """The arm of the MuJoCo task `task` (a stochact arm task id), made with `task_kwargs` (e.g. image_size)."""

    name = "MuJoCo arm"

    def __init__(self, task: str = "stochact/Reach-v0", task_kwargs: dict[str, Any] | None = None):
        env = gymnasium.make(task, **{"obs_mode": "image", **dict(task_kwargs or {})}).unwrapped
        if not isinstance(env, ArmEnv):
            env.close()
            raise ValueError(f"{task!r} is not a stochact arm task; the MuJoCo arm drives Reach, PushPen or PickPlace")
        self.task_id, self.task = task, env
        home = env.home * 1000.0
        workspace = Workspace(tuple(home + GRID_MM * env.grid_low), tuple(home + GRID_MM * env.grid_high))
        super().__init__(workspace, home, float(env.dt), watchdog_s=None)  # stepped by us: it cannot run away
        self._move = np.zeros(3, dtype=np.int64)
        self.observation, self.info = env.reset()

    def _grid(self, target: np.ndarray) -> np.ndarray:
        steps = (target / 1000.0 - self.task.home) / STEP
        grid = np.rint(steps).astype(np.int64)
        if np.abs(steps - grid).max() > 1e-6:
            raise RobotError(f"the MuJoCo arm moves on its {GRID_MM:.0f} mm grid; target {target.tolist()} mm is off "
                             f"it (use step_mm={GRID_MM:.0f})")
        return grid

    def _home(self, gripper_closed: bool, seed: int | None) -> None:
        self.observation, self.info = self.task.reset(seed=seed)
        self._move[:] = 0

    def home(self, gripper_closed: bool = False, seed: int | None = None):
        """Reset the task from `seed`; the task sets its own starting grip (Reach and PushPen closed, PickPlace
        open), whatever `gripper_closed` says."""
        super().home(gripper_closed, seed)
        self.gripper_closed = self.task.gripper_closed
        return self.state()

    def _move_to(self, target: np.ndarray) -> None:
        move = self._grid(target) - self.task.grid
        if np.abs(move).max() > 1:
            raise RobotError(f"the MuJoCo arm moves at most one {GRID_MM:.0f} mm grid step per control step, "
                             f"got {(move * GRID_MM).tolist()} mm")
        self._move = move

    def _set_gripper(self, closed: bool) -> None:
        pass  # applied with the move, in the task's own step

    def _measure(self) -> np.ndarray:
        return self.task.ee_pos * 1000.0

    def _wait_step(self) -> None:
        action = np.array([*(self._move + 1), int(self.gripper_closed)])
        self.observation, _, _, _, self.info = self.task.step(action)
        self._move[:] = 0

    def _halt(self) -> None:
        self._move[:] = 0  # the mocap target stays where the last step left it

    def _close(self) -> None:
        self.task.close()

    def outcome(self) -> tuple[bool, str | None, str | None]:
        return bool(self.info["is_success"]), self.info["failure"], self.info["mode"]


class MujocoCamera(Camera):
    """The task's top camera, as the task itself rendered it for its last observation."""

    name = "MuJoCo top camera"

    def __init__(self, arm: MujocoArm):
        self.arm = arm

    def read(self) -> np.ndarray:
        return self.arm.observation["image"]

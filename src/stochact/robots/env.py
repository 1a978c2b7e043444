"""A jogged arm and an overhead camera as a Gymnasium env with the simulated arm tasks' spaces.

`ArmDriverEnv` runs any `ArmDriver` with any `Camera`; `DobotRealEnv` (registered as `stochact/DobotReal-v0`) is it
for a Dobot Magician and an OpenCV camera, built from plain keyword arguments so that `gymnasium.make` and the
teleop command can make it. `make_arm_env("dobot:/dev/ttyUSB0", camera="0")` or `make_arm_env("mujoco:stochact/
Reach-v0")` picks the arm from a spec.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from stochact.robots import RobotError
from stochact.robots.calibration import Calibration, load_calibration
from stochact.robots.camera import Camera, Crop, OpenCVCamera, resize
from stochact.robots.driver import ArmDriver


class ArmDriverEnv(gymnasium.Env):
    """Jog an arm with the arm tasks' actions and observe it through a camera.

    ## Action Space
    `MultiDiscrete([3, 3, 3, 2])`, as in the simulated arm tasks: index 0/1/2 moves the tool by -1/0/+1 step of
    `step_mm` along the arm's x, y, z (its base frame); the last entry opens (0) or closes (1) the gripper. Moves are
    clipped to the workspace box.

    ## Observation Space
    `Dict`: `image` (S, S, 3) uint8, the camera picture cropped to the workspace and resized (and, with
    `first_frame`, `first_image`: the picture taken at reset); `ee_pos` float32 (3,) the measured tool position
    (m, arm base frame); `gripper` float32 (1,) 0 open / 1 closed.

    ## Rewards, Episode End
    A real arm cannot judge its own success: reward 0, never terminated, `info["is_success"]` None, so the operator
    saves the good takes (as the paper's operator did). A driver that can judge (the MuJoCo arm) reports its task's
    reward, success and failure, and ends the episode as the task does.

    ## Starting State
    `reset` stops the arm and brings the tool home with the gripper open (`home_gripper_closed` to close it).

    ## Arguments
    `driver`, `camera`; `image_size` (S, px); `step_mm` (one move action, mm); `crop` (None: the largest centred
    square); `picture_axes` (for teleop: the arm axes pointing right / up in the picture); `render_mode` (None |
    "rgb_array": the cropped picture at the camera's resolution); `first_frame`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, driver: ArmDriver, camera: Camera, image_size: int = 150, step_mm: float = 10.0,
                 crop: Crop | None = None, picture_axes: np.ndarray | None = None, render_mode: str | None = None,
                 first_frame: bool = False, home_gripper_closed: bool = False):
        if not isinstance(image_size, (int, np.integer)) or not 16 <= image_size <= 640:
            raise ValueError(f"image_size must be an int in [16, 640], got {image_size!r}")
        if not isinstance(step_mm, (int, float)) or not 0 < step_mm <= 50:
            raise ValueError(f"step_mm must be a number of mm in (0, 50], got {step_mm!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.driver, self.camera = driver, camera
        self.image_size, self.step_mm, self.crop = int(image_size), float(step_mm), crop
        self.render_mode, self.first_frame = render_mode, bool(first_frame)
        self.home_gripper_closed = bool(home_gripper_closed)
        # Default: the picture's right is the arm's -y and its up +x (camera above, picture top away from the base).
        self.picture_axes = np.array([[0, 1], [-1, 0]]) if picture_axes is None else np.asarray(picture_axes)
        self.dt = driver.period
        self.action_space = spaces.MultiDiscrete([3, 3, 3, 2])
        frame = spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
        self.observation_space = spaces.Dict({
            "image": frame, **({"first_image": frame} if self.first_frame else {}),
            "ee_pos": spaces.Box(-1.0, 1.0, (3,), np.float32),
            "gripper": spaces.Box(0.0, 1.0, (1,), np.float32),
        })
        self._view: np.ndarray | None = None  # the latest cropped picture, full resolution
        self._first_image: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"{type(self).__name__} takes no reset options, got {sorted(options)}")
        state = self._guarded(lambda: self.driver.home(self.home_gripper_closed, seed))
        image = self._picture()
        self._first_image = image if self.first_frame else None
        return self._observation(state, image), self._info(state)

    def step(self, action):
        move, close = self._validate_action(action)
        target = self.driver.workspace.clip(self.driver.commanded + self.step_mm * move)

        def step_arm():
            self.driver.move_to(target)
            self.driver.set_gripper(close)
            self.driver.wait_step()
            return self.driver.state()

        state = self._guarded(step_arm)
        outcome = self.driver.outcome()
        success, failure = (outcome[0], outcome[1]) if outcome is not None else (False, None)
        terminated = outcome is not None and (success or failure is not None)
        return self._observation(state, self._picture()), float(success), terminated, False, self._info(state)

    def _guarded(self, operation):
        """Run an arm operation; on any failure stop the arm before the error goes on."""
        try:
            return operation()
        except BaseException:
            try:
                self.driver.stop()
            except RobotError:
                pass  # the arm is not answering; the first error says why
            raise

    def emergency_stop(self) -> None:
        """Stop the arm now and refuse motion until the next reset."""
        self.driver.emergency_stop()

    def _validate_action(self, action) -> tuple[np.ndarray, bool]:
        arr = np.asarray(action)
        valid = (arr.shape == (4,) and np.issubdtype(arr.dtype, np.number) and np.all(np.isfinite(arr))
                 and np.all(arr == np.round(arr)) and np.all(arr >= 0) and np.all(arr < self.action_space.nvec))
        if not valid:
            raise ValueError(f"action must be 4 whole numbers in MultiDiscrete([3, 3, 3, 2]) [x, y, z, gripper], "
                             f"got {arr.tolist()!r}")
        arr = arr.astype(np.int64)
        return (arr[:3] - 1).astype(np.float64), bool(arr[3])

    def _picture(self) -> np.ndarray:
        frame = self.camera.read()
        crop = self.crop or Crop.centre_square(frame.shape)
        self._view = crop.apply(frame)
        return resize(self._view, self.image_size)

    def _observation(self, state, image: np.ndarray) -> dict[str, np.ndarray]:
        return {
            "image": image, **({"first_image": self._first_image.copy()} if self.first_frame else {}),
            "ee_pos": (state.position / 1000.0).astype(np.float32),
            "gripper": np.array([float(state.gripper_closed)], dtype=np.float32),
        }

    def _info(self, state) -> dict[str, Any]:
        outcome = self.driver.outcome()
        return {
            "is_success": None if outcome is None else outcome[0],
            "failure": None if outcome is None else outcome[1],
            "mode": None if outcome is None else outcome[2],
            "commanded_mm": state.commanded.copy(),
            "watchdog_stops": self.driver.watchdog_stops,
        }

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self._view if self._view is not None else resize(self.camera.read(), self.image_size)

    def close(self) -> None:
        try:
            self.driver.close()
        finally:
            self.camera.close()


def _calibration(calibration: str | os.PathLike | Calibration | None) -> Calibration | None:
    if calibration is None or isinstance(calibration, Calibration):
        return calibration
    return load_calibration(calibration)


class DobotRealEnv(ArmDriverEnv):
    """A Dobot Magician on `port` seen by the camera `camera` (device index, video file or URL), set up by the
    `calibration` file from `stochact arm-calibrate` (None: the driver's default box and a centred square crop).
    Further keyword arguments are `stochact.robots.dobot.DobotConfig` fields (end_effector, speed_mm_s, ...)."""

    def __init__(self, port: str, camera: str | int = "0", calibration: str | os.PathLike | None = None,
                 image_size: int = 150, step_mm: float = 10.0, render_mode: str | None = None,
                 first_frame: bool = False, **dobot_options: Any):
        from stochact.robots.dobot import DEFAULT_HOME, DEFAULT_WORKSPACE, DobotConfig, DobotMagician

        known = {f.name for f in dataclasses.fields(DobotConfig)} - {"port"}
        unknown = sorted(set(dobot_options) - known)
        if unknown:
            raise ValueError(f"unknown DobotReal option(s) {unknown}; known: port, camera, calibration, image_size, "
                             f"step_mm, render_mode, first_frame, {', '.join(sorted(known))}")
        config = DobotConfig(port=port, **dobot_options)
        setup = _calibration(calibration)
        # The camera first: it fails without moving anything, and a failed arm connection then releases it.
        source = OpenCVCamera(camera)
        try:
            workspace = setup.workspace if setup else DEFAULT_WORKSPACE
            driver = DobotMagician(config, workspace, setup.home if setup else DEFAULT_HOME)
        except BaseException:
            source.close()
            raise
        super().__init__(driver, source, image_size, step_mm, crop=setup.crop if setup else None,
                         picture_axes=setup.picture_axes if setup else None, render_mode=render_mode,
                         first_frame=first_frame)


def make_arm_env(arm: str, camera: str | int | None = None, **options: Any) -> ArmDriverEnv:
    """The env for the arm spec `arm`: "dobot:PORT" (with `camera`) or "mujoco:TASK_ID" (its own top camera).
    `options` go to the env (image_size, step_mm, calibration, render_mode, first_frame and, for the Dobot,
    DobotConfig fields)."""
    kind, _, target = arm.partition(":")
    if kind == "dobot" and target:
        if camera is None:
            raise ValueError("a Dobot needs a camera: pass --camera (a device index such as 0, a video file or a URL)")
        return DobotRealEnv(target, camera, **options)
    if kind == "mujoco" and target:
        from stochact.robots.mujoco_arm import MujocoArm, MujocoCamera
        from stochact.teleop.inputs import picture_axes

        size = options.pop("image_size", 150)
        driver = MujocoArm(target, {"image_size": size})
        return ArmDriverEnv(driver, MujocoCamera(driver), size, step_mm=options.pop("step_mm", 10.0),
                            picture_axes=picture_axes(driver.task), **options)
    raise ValueError(f"unknown arm {arm!r}; known arms: dobot:PORT (e.g. dobot:/dev/ttyUSB0), mujoco:TASK_ID "
                     "(e.g. mujoco:stochact/Reach-v0)")


__all__ = ["ArmDriverEnv", "DobotRealEnv", "make_arm_env"]

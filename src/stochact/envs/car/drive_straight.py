"""stochact/DriveStraight-v0: drive 8 ft straight ahead with two mismatched motors and no feedback."""

from __future__ import annotations

from typing import Any

import numpy as np

from stochact.envs.car.base import CarEnv
from stochact.envs.car.track import PlainFloor

GOAL_DISTANCE = 2.44
"""8 ft, the paper's success distance (m)."""
CORRIDOR = 0.30
"""Allowed lateral distance from the straight line ahead (m)."""
SPEED_BANDS = (0.267, 0.333)
"""Mean-speed edges (m/s) between the "slow", "medium" and "fast" modes: thirds of the demonstrators' range."""
STEP_MODE_STEPS = 5
"""Steps (1 s) over which `info["step_mode"]` averages the forward speed: long enough that a car holding one
speed keeps one mode through the motors' jitter, short enough to see a change of style within the episode."""


class DriveStraightEnv(CarEnv):
    """Drive the RC car 2.44 m forward while staying within 0.30 m of the line ahead.

    ## Description
    The paper's first car task. The two motors differ in gain, dead zone and curve (a fixed draw per
    env from `car_seed`), and there is no speed or torque feedback, so equal PWM does not go straight:
    the demonstrator must command (left, right) pairs on this car's matched curve, and it chooses a
    different speed in each demonstration. The floor is plain, so the sensors always read zero and a
    policy has nothing to steer by; only a joint choice of (left, right) keeps the car straight.

    ## Action Space
    `Box(0, 1, (2,), float32)`: normalised PWM duty (left, right), held for 0.2 s. Out-of-range, NaN or
    wrongly shaped actions raise ValueError.

    ## Observation Space
    `Box(0, 1, (8,), float32)`: the eight photosensor bits, left to right (all zero on this floor).

    ## Rewards
    Forward progress (m) in the step; `info["distance"]` and `info["lateral"]` give the position.

    ## Starting State
    At rest at the origin facing +x, with lateral offset ~ N(0, 1 cm) and heading ~ N(0, 0.5 deg):
    the demonstrator places the car by hand on the start mark.

    ## Episode End
    Success (terminated): 2.44 m forward within the corridor. Failure (terminated, `info["failure"]
    = "off_course"`): more than 0.30 m sideways, or 0.30 m behind the start. Truncation: 150 steps (30 s).
    `info["mode"]`: "slow" / "medium" / "fast" by the mean forward speed so far, once 0.3 m is covered.
    `info["step_mode"]`: the same bands applied to the forward speed over the last second (None before 0.3 m),
    and `info["mode_switches"]` how often it has changed so far in the episode: a driver that keeps one style
    switches 0 times.

    ## Arguments
    `car_seed` (default 0) picks the car; `mismatch` (default 1) scales its motor differences;
    `render_mode` None or "rgb_array".
    """

    MODES = ("slow", "medium", "fast")
    _PX_PER_M = 200.0

    def __init__(self, car_seed: int = 0, mismatch: float = 1.0, render_mode: str | None = None):
        super().__init__(car_seed=car_seed, mismatch=mismatch, render_mode=render_mode)
        self._floor = PlainFloor()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        lateral, heading = self.np_random.normal(0.0, [0.01, np.deg2rad(0.5)])
        self._start(np.array([0.0, lateral, heading]))
        self._step_mode, self._mode_switches = None, 0
        return self._obs(), self._info(success=False, failure=None)

    def step(self, action: np.ndarray):
        x_before = self.car.pose[0]
        self._drive(action)
        step_mode = self._recent_mode()
        if step_mode is not None:
            self._mode_switches += self._step_mode is not None and step_mode != self._step_mode
            self._step_mode = step_mode
        x, y, _ = self.car.pose
        success = bool(x >= GOAL_DISTANCE and abs(y) <= CORRIDOR)
        off_course = bool(abs(y) > CORRIDOR or x < -CORRIDOR)
        failure = "off_course" if off_course and not success else None
        info = self._info(success=success, failure=failure)
        return self._obs(), float(x - x_before), success or off_course, False, info

    def _obs(self) -> np.ndarray:
        return self.car.sensor_bits(self._floor).astype(np.float32)

    def _mode(self) -> str | None:
        x = self.car.pose[0]
        if x < 0.3 or self.elapsed == 0:
            return None
        return self.MODES[int(np.searchsorted(SPEED_BANDS, x / self.elapsed))]

    def _recent_mode(self) -> str | None:
        """The mode of the forward speed over the last `STEP_MODE_STEPS` steps (fewer at the start)."""
        if self.car.pose[0] < 0.3 or len(self._path) < 2:
            return None
        back = min(STEP_MODE_STEPS, len(self._path) - 1)
        speed = (self._path[-1][0] - self._path[-1 - back][0]) / (back * self.dt)
        return self.MODES[int(np.searchsorted(SPEED_BANDS, speed))]

    def _info(self, success: bool, failure: str | None) -> dict[str, Any]:
        x, y, heading = self.car.pose
        return {
            "is_success": success,
            "failure": failure,
            "mode": self._mode(),
            "step_mode": self._step_mode,
            "mode_switches": self._mode_switches,
            "position": np.array([x, y]),
            "distance": float(x),
            "lateral": float(y),
            "heading": float(heading),
            "speed": self.car.speed,
        }

    def _bounds(self) -> tuple[float, float, float, float]:
        return (-0.2, GOAL_DISTANCE + 0.3, -CORRIDOR - 0.15, CORRIDOR + 0.15)

    def _draw_floor(self, image: np.ndarray) -> None:
        for side in (-CORRIDOR, CORRIDOR):
            self._stroke(image, np.array([[0.0, side], [GOAL_DISTANCE, side]]), 0.006, (230, 150, 150))
        self._stroke(image, np.array([[GOAL_DISTANCE, -CORRIDOR], [GOAL_DISTANCE, CORRIDOR]]), 0.01, (60, 170, 60))
        self._stroke(image, np.array([[0.0, -0.05], [0.0, 0.05]]), 0.006, (150, 150, 150))

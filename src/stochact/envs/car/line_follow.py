"""stochact/LineFollow-v0: follow a dark tape line around a course with turns both ways."""

from __future__ import annotations

from typing import Any

import numpy as np

from stochact.envs.car.base import CarEnv
from stochact.envs.car.track import Line, default_course

LOST_LIMIT = 2.0
"""Seconds with no sensor on the line after which the episode fails ("lost_line")."""
FINISH_MARGIN = 0.05
"""The course is complete when progress comes within this distance (m) of the end of the tape."""


class LineFollowEnv(CarEnv):
    """Follow a 13.6 m tape line (turns both ways: a hairpin right, three lefts, an S-bend) as fast as possible.

    ## Description
    The paper's second car task. The car sees the tape only through its eight photosensors; the figure
    that matters is the completion time. The same mismatched car as in DriveStraight (`car_seed`).

    ## Action Space
    `Box(0, 1, (2,), float32)`: normalised PWM duty (left, right), held for 0.2 s. Out-of-range, NaN or
    wrongly shaped actions raise ValueError.

    ## Observation Space
    `Box(0, 1, (8,), float32)`: the eight photosensor bits, left to right; "00011000" centred on the
    line, "11000000" when the line is under the left edge of the bar (turn left).

    ## Rewards
    Progress along the line (m) in the step. `info["progress"]` is the arclength reached so far,
    `info["elapsed"]` the time (s), `info["lost_time"]` how long the bar has seen no tape.

    ## Starting State
    At rest at the start of the tape, lateral offset ~ N(0, 3 mm), heading ~ N(0, 2 deg).

    ## Episode End
    Success (terminated): progress within 5 cm of the end of the course without ever losing the line
    for more than 2 s. Failure (terminated, `info["failure"] = "lost_line"`): no sensor on the tape for
    more than 2 s. Truncation: 600 steps (120 s). No discrete modes (`MODES = ()`, `info["mode"]` None):
    the demonstrators' styles are continuous mixtures of speed, reaction and turning.

    ## Arguments
    `car_seed` (default 0) picks the car; `mismatch` (default 1) scales its motor differences;
    `render_mode` None or "rgb_array".
    """

    MODES = ()

    def __init__(self, car_seed: int = 0, mismatch: float = 1.0, render_mode: str | None = None):
        super().__init__(car_seed=car_seed, mismatch=mismatch, render_mode=render_mode)
        self._floor = self.line = Line(default_course())
        self.progress = 0.0
        self.lost_time = 0.0
        self.bits = np.zeros(8, np.uint8)
        """The current sensor reading (uint8, (8,)), as in the last observation."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        lateral, heading = self.np_random.normal(0.0, [0.003, np.deg2rad(2.0)])
        self._start(np.array([0.0, lateral, heading]))
        self.progress = 0.0
        self.lost_time = 0.0
        self.bits = self.car.sensor_bits(self.line)
        return self.bits.astype(np.float32), self._info(success=False, failure=None)

    def step(self, action: np.ndarray):
        before = self.progress
        self._drive(action)
        sensors = self.car.sensor_points()  # (8, 2)
        lateral, along = self.line.project(np.vstack([sensors, sensors.mean(axis=0)]))  # one query: bits + bar centre
        self.bits = (np.abs(lateral[:-1]) < 0.5 * self.line.width).astype(np.uint8)
        self.lost_time = 0.0 if self.bits.any() else self.lost_time + self.dt
        # Progress only counts while the bar is over the tape's neighbourhood and moving along it, so a
        # car that wanders off cannot pick up credit from another stretch of the course.
        if abs(lateral[-1]) < 0.1 and along[-1] <= self.progress + 0.5:
            self.progress = max(self.progress, float(along[-1]))
        success = self.progress >= self.line.length - FINISH_MARGIN
        lost = self.lost_time > LOST_LIMIT + 1e-9
        failure = "lost_line" if lost and not success else None
        info = self._info(success=success, failure=failure)
        return self.bits.astype(np.float32), self.progress - before, success or lost, False, info

    def bearing_to_line(self, lookahead: float) -> float:
        """Angle (rad, > 0 to the left) from the car's heading to the tape `lookahead` m past the nearest point.

        What the person watching the car sees when the bar has lost the tape.
        """
        bar = self.car.sensor_points().mean(axis=0, keepdims=True)
        _, along = self.line.project(bar)
        target = self.line.point_at(float(along[0]) + lookahead)
        x, y, heading = self.car.pose
        bearing = np.arctan2(target[1] - y, target[0] - x) - heading
        return float((bearing + np.pi) % (2 * np.pi) - np.pi)

    def _info(self, success: bool, failure: str | None) -> dict[str, Any]:
        return {
            "is_success": bool(success),
            "failure": failure,
            "mode": None,
            "position": self.car.pose[:2].copy(),
            "progress": self.progress,
            "elapsed": self.elapsed,
            "lost_time": self.lost_time,
            "speed": self.car.speed,
        }

    def _bounds(self) -> tuple[float, float, float, float]:
        lo, hi = self.line.points.min(axis=0) - 0.4, self.line.points.max(axis=0) + 0.4
        return (lo[0], hi[0], lo[1], hi[1])

    def _draw_floor(self, image: np.ndarray) -> None:
        self._stroke(image, self.line.points, self.line.width, (25, 25, 25))

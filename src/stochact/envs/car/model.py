"""The RC car: a differential-drive chassis with two mismatched PWM motors and an 8-photosensor bar.

Modelled on the paper's car (TI Robot Systems Learning Kit): two independently driven wheels, open-loop
PWM with no speed or torque feedback, and a row of eight reflectance sensors under the front bumper.
Pure numpy and free of Gymnasium, so the same model can run behind the UDP link.

Frames: world x forward along the start heading, y to the left, heading in radians counter-clockwise.
Sensor bit 0 is the leftmost sensor, so "11000000" means the line is under the left edge of the bar.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import numpy as np

NUM_SENSORS = 8


class Floor(Protocol):
    """Anything the photosensors can look at."""

    def is_dark(self, points: np.ndarray) -> np.ndarray:
        """Boolean (N,) mask: True where world points (N, 2) lie on the dark line."""
        ...


@dataclasses.dataclass(frozen=True)
class MotorParams:
    """One motor + gearbox + wheel: PWM duty in [0, 1] to steady-state wheel rim speed (m/s).

    speed = max_speed * ((pwm - dead_zone) / (1 - dead_zone)) ** exponent above the dead zone, 0 below.
    The exponent bends the curve, so the PWM ratio that matches two different motors depends on speed.
    """

    max_speed: float = 0.60
    """Rim speed at full duty (m/s)."""
    dead_zone: float = 0.10
    """Duty below which static friction stalls the motor."""
    exponent: float = 1.0
    """Curvature of the duty-to-speed curve (1 = linear above the dead zone)."""

    def __post_init__(self) -> None:
        if not self.max_speed > 0:
            raise ValueError(f"MotorParams.max_speed must be > 0 m/s, got {self.max_speed}")
        if not 0 <= self.dead_zone < 1:
            raise ValueError(f"MotorParams.dead_zone must be in [0, 1), got {self.dead_zone}")
        if not self.exponent > 0:
            raise ValueError(f"MotorParams.exponent must be > 0, got {self.exponent}")

    def speed(self, pwm: np.ndarray | float) -> np.ndarray:
        """Steady-state rim speed (m/s) for duty `pwm` (array-friendly)."""
        u = np.clip((np.asarray(pwm, dtype=np.float64) - self.dead_zone) / (1.0 - self.dead_zone), 0.0, 1.0)
        return self.max_speed * u**self.exponent

    def pwm(self, speed: np.ndarray | float) -> np.ndarray:
        """Duty that gives steady-state rim speed `speed` (inverse of `speed`; 0 for speed <= 0)."""
        v = np.clip(np.asarray(speed, dtype=np.float64) / self.max_speed, 0.0, 1.0)
        return np.where(v > 0, self.dead_zone + (1.0 - self.dead_zone) * v ** (1.0 / self.exponent), 0.0)


@dataclasses.dataclass(frozen=True)
class CarParams:
    """Geometry and motors of one car. Defaults: a nominal car with identical motors."""

    left: MotorParams = MotorParams()
    right: MotorParams = MotorParams()
    wheel_base: float = 0.14
    """Distance between the wheel contact points (m); RSLK chassis."""
    motor_time_constant: float = 0.08
    """First-order lag of wheel speed behind its steady-state value (s); same for both wheels."""
    sensor_offset: float = 0.075
    """Distance of the sensor bar ahead of the axle (m)."""
    sensor_pitch: float = 0.009525
    """Spacing of the eight sensors (m); QTR-8 bar, 3/8 in."""
    substep: float = 0.01
    """Internal integration step (s); commands arrive at 5 Hz, the dynamics run at 100 Hz."""

    def __post_init__(self) -> None:
        for name in ("wheel_base", "motor_time_constant", "sensor_pitch", "substep"):
            if not getattr(self, name) > 0:
                raise ValueError(f"CarParams.{name} must be > 0, got {getattr(self, name)}")

    @classmethod
    def sample(cls, rng: np.random.Generator, mismatch: float = 1.0) -> CarParams:
        """A car with its own motor pair: gain, dead zone and curve differ per motor.

        `mismatch` scales the spread (0 gives the nominal car). Hobby gear motors of one batch differ
        by roughly +-10% in speed and a few percent of duty in stall threshold.
        """
        if mismatch < 0:
            raise ValueError(f"mismatch must be >= 0, got {mismatch}")

        def motor() -> MotorParams:
            return MotorParams(
                max_speed=0.60 * (1.0 + mismatch * rng.uniform(-0.12, 0.12)),
                dead_zone=float(np.clip(0.10 + mismatch * rng.uniform(-0.05, 0.05), 0.0, 0.5)),
                exponent=float(1.0 + mismatch * rng.uniform(-0.2, 0.2)),
            )

        return cls(left=motor(), right=motor())

    def sensor_positions(self) -> np.ndarray:
        """Sensor points in the car frame (8, 2): x ahead of the axle, y to the left; index 0 leftmost."""
        lateral = (3.5 - np.arange(NUM_SENSORS)) * self.sensor_pitch
        return np.stack([np.full(NUM_SENSORS, self.sensor_offset), lateral], axis=1)

    def matched_pwm(self, speed: np.ndarray | float) -> np.ndarray:
        """(left, right) duties that drive both wheels at `speed` (m/s): the car's straight-line curve.

        Shape (..., 2). What a practised driver of this car has learnt; the env's demonstrators use it.
        """
        return np.stack([self.left.pwm(speed), self.right.pwm(speed)], axis=-1)


class Car:
    """Integrates one car's pose and wheel speeds under piecewise-constant PWM commands."""

    def __init__(self, params: CarParams = CarParams()):
        self.params = params
        self._sensors_car = params.sensor_positions()
        self.pose = np.zeros(3)  # (x, y, heading)
        self.wheel_speeds = np.zeros(2)  # (left, right) rim speeds, m/s

    def reset(self, pose: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Place the car at rest at `pose` = (x, y, heading)."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"pose must be 3 finite numbers (x, y, heading), got {pose!r}")
        self.pose = pose.copy()
        self.wheel_speeds = np.zeros(2)

    def step(self, left_pwm: float, right_pwm: float, dt: float) -> None:
        """Hold duties (left_pwm, right_pwm) for `dt` seconds, integrating at `params.substep`."""
        if not (0.0 <= left_pwm <= 1.0 and 0.0 <= right_pwm <= 1.0):  # also rejects NaN
            raise ValueError(f"PWM duties must be in [0, 1], got left={left_pwm}, right={right_pwm}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt}")
        p = self.params
        target_left, target_right = float(p.left.speed(left_pwm)), float(p.right.speed(right_pwm))
        n = max(1, int(round(dt / p.substep)))
        h = dt / n
        decay = math.exp(-h / p.motor_time_constant)
        x, y, th = (float(v) for v in self.pose)
        v_left, v_right = (float(v) for v in self.wheel_speeds)
        for _ in range(n):  # plain floats: ~20x faster than numpy on 2-vectors
            v_left = target_left + (v_left - target_left) * decay
            v_right = target_right + (v_right - target_right) * decay
            v = 0.5 * (v_left + v_right)
            w = (v_right - v_left) / p.wheel_base
            # Exact arc for constant (v, w) over the substep; the chord form has no 1/w singularity.
            half = 0.5 * w * h
            chord = v * h * (math.sin(half) / half if abs(half) > 1e-9 else 1.0)
            x += chord * math.cos(th + half)
            y += chord * math.sin(th + half)
            th += w * h
        self.pose = np.array([x, y, (th + math.pi) % (2 * math.pi) - math.pi])
        self.wheel_speeds = np.array([v_left, v_right])

    @property
    def speed(self) -> float:
        """Forward speed of the axle centre (m/s)."""
        return float(self.wheel_speeds.mean())

    def sensor_points(self) -> np.ndarray:
        """World positions (8, 2) of the photosensors, index 0 leftmost."""
        x, y, th = self.pose
        c, s = np.cos(th), np.sin(th)
        rot = np.array([[c, -s], [s, c]])
        return self._sensors_car @ rot.T + np.array([x, y])

    def sensor_bits(self, floor: Floor) -> np.ndarray:
        """The 8-bit line image: uint8 (8,), 1 where the dark line is under the sensor."""
        return floor.is_dark(self.sensor_points()).astype(np.uint8)

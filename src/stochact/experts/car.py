"""Demonstrators for the RC-car tasks: a person on the two analog triggers, watching the car.

Each demonstration has its own style (a speed; for line following also a reaction point and a way of
turning), drawn in `reset()` and kept for the episode; `act()` is that demonstrator. `sample(n)` is the
population in the current state: each draw comes from a freshly drawn style, so its spread is the
spread a policy trained on many demonstrations sees for this observation, and drawing left and right
from different rows is the independent-marginal baseline the tasks are built to expose.

Both demonstrators know their car's matched-duty curve (`CarParams.matched_pwm`), as a practised
driver does, and press each trigger with a little independent jitter.
"""

from __future__ import annotations

import dataclasses

import gymnasium
import numpy as np

from stochact.envs.car.model import NUM_SENSORS
from stochact.experts.base import Expert

_SENSOR_INDEX = np.arange(NUM_SENSORS) - 3.5  # sensor positions in pitches, < 0 left of centre


@dataclasses.dataclass(frozen=True)
class DriveStraightStyle:
    """How the DriveStraight demonstrator drives. Defaults give the paper's wide PWM histograms."""

    speed_range: tuple[float, float] = (0.2, 0.4)
    """Per-demonstration speed (m/s), uniform: slow to fast on the same matched curve."""
    heading_gain: float = 0.4
    """Yaw rate (rad/s) commanded per radian of heading error: the watcher's correction."""
    lateral_gain: float = 0.4
    """Yaw rate (rad/s) commanded per metre of sideways drift."""
    jitter: float = 0.01
    """Std of the independent per-trigger noise (normalised PWM)."""

    def __post_init__(self) -> None:
        lo, hi = self.speed_range
        if not 0 < lo <= hi:
            raise ValueError(f"speed_range must satisfy 0 < low <= high (m/s), got {self.speed_range}")
        for name in ("heading_gain", "lateral_gain", "jitter"):
            if getattr(self, name) < 0:
                raise ValueError(f"DriveStraightStyle.{name} must be >= 0, got {getattr(self, name)}")


def _check_count(n: int) -> None:
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"sample(n) needs a whole number of draws n >= 1, got {n!r}")


def _duties(env: gymnasium.Env, left_speed: np.ndarray, right_speed: np.ndarray, jitter: float, rng: np.random.Generator) -> np.ndarray:
    """Wheel-speed targets (n,) each -> jittered duties (n, 2) in [0, 1] through the car's inverse curves."""
    params = env.car.params
    duties = np.stack([params.left.pwm(left_speed), params.right.pwm(right_speed)], axis=1)
    duties = duties + rng.normal(0.0, jitter, duties.shape)
    return np.clip(duties, 0.0, 1.0).astype(env.action_space.dtype)


class DriveStraightExpert(Expert):
    """Picks a speed per demonstration and drives the matched pair, nudging against the drift it sees."""

    def __init__(self, env: gymnasium.Env, seed: int | None = None, style: DriveStraightStyle = DriveStraightStyle()):
        super().__init__(env, seed)
        self.style = style
        self.speed = float(np.mean(style.speed_range))

    def reset(self) -> None:
        self.speed = float(self.np_random.uniform(*self.style.speed_range))

    def _act(self, speeds: np.ndarray) -> np.ndarray:
        _, y, heading = self.env.car.pose
        yaw_rate = -(self.style.heading_gain * heading + self.style.lateral_gain * y)
        half_diff = 0.5 * yaw_rate * self.env.car.params.wheel_base
        return _duties(self.env, speeds - half_diff, speeds + half_diff, self.style.jitter, self.np_random)

    def act(self) -> np.ndarray:
        return self._act(np.array([self.speed]))[0]

    def sample(self, n: int) -> np.ndarray:
        _check_count(n)
        return self._act(self.np_random.uniform(*self.style.speed_range, size=n))


@dataclasses.dataclass(frozen=True)
class LineFollowStyle:
    """The spread of LineFollow demonstrators (the paper: swift or late correction, fast or slow turns)."""

    speed_range: tuple[float, float] = (0.18, 0.30)
    """Cruise speed on straights (m/s), uniform per demonstration."""
    p_swift: float = 0.5
    """Probability that a demonstrator corrects at small deviations ("00110000") rather than at the edge."""
    swift_threshold: float = 1.0
    """Line offset (sensor pitches from the bar centre) at which swift demonstrators start turning."""
    late_threshold: float = 2.0
    """Offset at which late demonstrators start turning: only near the edge of the bar ("01100000", "11000000")."""
    p_fast_turn: float = 0.5
    """Probability that a demonstrator turns at speed rather than slowing down into the turn."""
    fast_turn_speed: float = 1.0
    """Inner-wheel speed while turning, as a fraction of cruise speed, for fast turners (turn at speed)."""
    slow_turn_speed: float = 0.1
    """The same for slow turners, who drop the inner wheel and creep round."""
    turn_gain: float = 0.055
    """Outer-wheel speed above the inner one (m/s) per sensor pitch of offset while turning."""
    recover_lookahead: float = 0.15
    """How far along the tape (m) a demonstrator aims when the bar has lost it."""
    jitter: float = 0.01
    """Std of the independent per-trigger noise (normalised PWM)."""

    def __post_init__(self) -> None:
        lo, hi = self.speed_range
        if not 0 < lo <= hi:
            raise ValueError(f"speed_range must satisfy 0 < low <= high (m/s), got {self.speed_range}")
        if not self.recover_lookahead > 0:
            raise ValueError(f"LineFollowStyle.recover_lookahead must be > 0 m, got {self.recover_lookahead}")
        for name in ("p_swift", "p_fast_turn"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"LineFollowStyle.{name} must be a probability in [0, 1], got {getattr(self, name)}")
        for name in ("swift_threshold", "late_threshold", "fast_turn_speed", "slow_turn_speed", "turn_gain", "jitter"):
            if getattr(self, name) < 0:
                raise ValueError(f"LineFollowStyle.{name} must be >= 0, got {getattr(self, name)}")


class LineFollowExpert(Expert):
    """Steers by the sensor bar like the paper's demonstrators; when the bar sees nothing it steers by eye.

    Offset e = mean position of the lit sensors in pitches (< 0: line on the left). Inside its
    threshold a demonstrator drives the matched pair at cruise speed; beyond it, it turns towards the
    line: the inner wheel at its turning speed (cruise for fast turners, a fraction of it for slow ones) and
    the outer wheel `turn_gain * |e|` faster. So a fast turner's inner wheel can outrun a slow
    turner's outer one, and mixing the two trigger by trigger turns the car the wrong way. With no
    sensor lit it steers by eye (the true state) back onto the tape ahead, as the watcher would.
    """

    def __init__(self, env: gymnasium.Env, seed: int | None = None, style: LineFollowStyle = LineFollowStyle()):
        super().__init__(env, seed)
        self.style = style
        self._episode = self._draw_styles(1)

    def _draw_styles(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = self.style
        cruise = self.np_random.uniform(*s.speed_range, size=n)
        threshold = np.where(self.np_random.random(n) < s.p_swift, s.swift_threshold, s.late_threshold)
        turn_speed = np.where(self.np_random.random(n) < s.p_fast_turn, s.fast_turn_speed, s.slow_turn_speed)
        return cruise, threshold, turn_speed

    def reset(self) -> None:
        self._episode = self._draw_styles(1)

    def _act(self, cruise: np.ndarray, threshold: np.ndarray, turn_speed: np.ndarray) -> np.ndarray:
        bits = self.env.bits.astype(bool)
        if not bits.any():
            return self._recover(cruise)
        offset = float(_SENSOR_INDEX[bits].mean())
        turning = np.abs(offset) >= threshold
        inner = np.where(turning, cruise * turn_speed, cruise)
        outer = inner + np.where(turning, self.style.turn_gain * abs(offset), 0.0)
        left, right = (inner, outer) if offset < 0 else (outer, inner)
        return _duties(self.env, left, right, self.style.jitter, self.np_random)

    def _recover(self, cruise: np.ndarray) -> np.ndarray:
        """Off the tape: steer by eye onto the line ahead (pure pursuit at half cruise speed)."""
        lookahead = self.style.recover_lookahead
        bearing = self.env.bearing_to_line(lookahead)
        forward = 0.5 * cruise
        yaw_rate = 2.0 * forward * np.sin(bearing) / lookahead  # pure-pursuit curvature times speed
        half_diff = 0.5 * yaw_rate * self.env.car.params.wheel_base
        return _duties(self.env, forward - half_diff, forward + half_diff, self.style.jitter, self.np_random)

    def act(self) -> np.ndarray:
        return self._act(*self._episode)[0]

    def sample(self, n: int) -> np.ndarray:
        _check_count(n)
        return self._act(*self._draw_styles(n))

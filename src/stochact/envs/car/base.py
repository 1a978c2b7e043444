"""What both car tasks share: spaces, the fixed car of an env instance, action checks and the picture."""

from __future__ import annotations

import gymnasium
import numpy as np

from stochact.envs.car.model import NUM_SENSORS, Car, CarParams, Floor


class CarEnv(gymnasium.Env):
    """Base for the car tasks. Subclasses define `reset`, `step` and `_draw_floor`.

    The car (its motor mismatch) is drawn once from `car_seed` when the env is built, not per episode:
    a policy that sees only eight sensor bits can learn to drive one car, never to identify a new one.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}
    dt = 0.2
    """Seconds of simulated time per command (5 Hz, as the paper's UDP link)."""
    MODES: tuple[str, ...] = ()
    _floor: Floor  # what the sensors look at; set by each task
    _PX_PER_M = 100.0  # picture scale; DriveStraight's narrow strip uses more

    def __init__(self, car_seed: int = 0, mismatch: float = 1.0, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.car = Car(CarParams.sample(np.random.default_rng(car_seed), mismatch))
        self.observation_space = gymnasium.spaces.Box(0.0, 1.0, (NUM_SENSORS,), np.float32)
        self.action_space = gymnasium.spaces.Box(np.zeros(2, np.float32), np.ones(2, np.float32), dtype=np.float32)
        self.elapsed = 0.0
        self._path: list[np.ndarray] = []
        self._background: np.ndarray | None = None

    def _check_action(self, action: np.ndarray) -> tuple[float, float]:
        """(left, right) duties; anything but a finite pair inside [0, 1]^2 raises (never clipped)."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,) = (left, right) PWM, got shape {a.shape}")
        if not np.all((a >= 0.0) & (a <= 1.0)):  # NaN fails both comparisons
            raise ValueError(f"action must be PWM duties in [0, 1], got {a.tolist()}")
        return float(a[0]), float(a[1])

    def _drive(self, action: np.ndarray) -> None:
        left, right = self._check_action(action)
        self.car.step(left, right, self.dt)
        self.elapsed += self.dt
        self._path.append(self.car.pose[:2].copy())

    def _start(self, pose: np.ndarray) -> None:
        self.car.reset(pose)
        self.elapsed = 0.0
        self._path = [self.car.pose[:2].copy()]

    # --- rendering -------------------------------------------------------------------------------
    def _bounds(self) -> tuple[float, float, float, float]:
        """World (x_min, x_max, y_min, y_max) of the picture."""
        raise NotImplementedError

    def _draw_floor(self, image: np.ndarray) -> None:
        raise NotImplementedError

    def _to_px(self, points: np.ndarray) -> np.ndarray:
        x_min, _, _, y_max = self._bounds()
        cols = (points[:, 0] - x_min) * self._PX_PER_M
        rows = (y_max - points[:, 1]) * self._PX_PER_M
        return np.stack([rows, cols], axis=1)

    def _stroke(self, image: np.ndarray, points: np.ndarray, width: float, color: tuple[int, int, int]) -> None:
        """Draw a polyline (world metres) `width` metres wide by stamping discs every half pixel."""
        if len(points) == 1:
            dense = points
        else:
            seg = np.diff(points, axis=0)
            n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) * self._PX_PER_M * 2).astype(int))
            t = np.concatenate([np.arange(k) / k for k in n])
            start = np.repeat(points[:-1], n, axis=0)
            dense = np.concatenate([start + np.repeat(seg, n, axis=0) * t[:, None], points[-1:]])
        radius = max(0.5, 0.5 * width * self._PX_PER_M)
        r = int(np.ceil(radius))
        dr, dc = np.mgrid[-r : r + 1, -r : r + 1]
        disc = dr**2 + dc**2 <= radius**2
        dr, dc = dr[disc], dc[disc]
        px = np.round(self._to_px(dense)).astype(int)
        rows = (px[:, 0:1] + dr[None]).ravel()
        cols = (px[:, 1:2] + dc[None]).ravel()
        keep = (rows >= 0) & (rows < image.shape[0]) & (cols >= 0) & (cols < image.shape[1])
        image[rows[keep], cols[keep]] = color

    def render(self) -> np.ndarray | None:
        """Top-down RGB picture: floor, line, the path so far, the car and its lit sensors."""
        if self.render_mode != "rgb_array":
            return None
        if self._background is None:
            x_min, x_max, y_min, y_max = self._bounds()
            shape = (int(np.ceil((y_max - y_min) * self._PX_PER_M)), int(np.ceil((x_max - x_min) * self._PX_PER_M)), 3)
            self._background = np.full(shape, 235, np.uint8)
            self._draw_floor(self._background)
        image = self._background.copy()
        self._stroke(image, np.array(self._path), 0.006, (40, 110, 220))
        x, y, th = self.car.pose
        c, s = np.cos(th), np.sin(th)
        half_width = 0.5 * self.car.params.wheel_base
        body = np.array([[-0.05, -half_width], [0.09, -half_width], [0.09, half_width], [-0.05, half_width], [-0.05, -half_width]])
        body = body @ np.array([[c, s], [-s, c]]) + np.array([x, y])
        self._stroke(image, body, 0.01, (200, 60, 40))
        bits = self.car.sensor_bits(self._floor)
        for point, bit in zip(self.car.sensor_points(), bits):
            self._stroke(image, point[None], 0.008, (250, 200, 0) if bit else (90, 90, 90))
        return image

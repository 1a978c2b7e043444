"""A car over the UDP link as a Gymnasium env, so teleop and `drive` treat a real car like a task.

Each `step(action)` sends the command, waits out the rest of the 0.2 s control period, then polls the
car for its sensors by re-sending the same command: the car drops it as a duplicate (the motors are
untouched) but answers with a fresh reading, and if the first copy was lost the second one lands --
two chances per period before the car's 0.5 s watchdog stops it. The env paces itself, so a caller's
loop need not sleep. A real car cannot tell success, so `info["is_success"]` is None.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium
import numpy as np

from stochact.link import LinkError, check_positive
from stochact.link.auth import CarKey
from stochact.link.car_server import CAR_TASKS
from stochact.link.client import CarClient
from stochact.link.protocol import Sensors


class RemoteCarEnv(gymnasium.Env):
    """The car at `car` ("HOST:PORT"), with the spaces and control rate of the car task `task`.

    `key` is the car's pairing key; None speaks the unauthenticated version 1, for a bench test.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, car: str, key: CarKey | None, task: str = "stochact/DriveStraight-v0",
                 render_mode: str | None = None, connect_timeout: float = 2.0, reply_timeout: float = 0.03,
                 time_scale: float = 1.0):
        """`time_scale` > 1 runs the control loop faster than real time, for a car-sim started with the
        same `--time-scale`; a real car needs 1. It and both timeouts must be finite and > 0."""
        for name, value in (("time_scale", time_scale), ("connect_timeout", connect_timeout),
                            ("reply_timeout", reply_timeout)):
            check_positive(name, value)
        if task not in CAR_TASKS:
            raise LinkError(f"unknown car task {task!r}; car tasks: {', '.join(CAR_TASKS)}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        template = gymnasium.make(task)
        self.observation_space = template.observation_space
        self.action_space = template.action_space
        self.dt = float(template.unwrapped.dt)
        self._period = self.dt / time_scale  # wall-clock seconds per control step
        template.close()
        self.task, self.render_mode = task, render_mode
        self.connect_timeout, self.reply_timeout = connect_timeout, reply_timeout
        self.client = CarClient(car, key)
        self._duties = (0.0, 0.0)
        self._next_tick = 0.0
        self._reading: Sensors | None = None

    def _obs(self) -> np.ndarray:
        bits = self._reading.bit_list(self.observation_space.shape[0]) if self._reading else [0] * 8
        return np.asarray(bits, dtype=self.observation_space.dtype)

    def _info(self) -> dict[str, Any]:
        age = None if self.client.latest_at is None else time.monotonic() - self.client.latest_at
        return {
            "is_success": None, "failure": None, "mode": None,
            "reading_age": age,  # seconds since the newest sensor reading arrived
            "link": dict(self.client.counters),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._reading = self.client.connect(self.connect_timeout)
        self._duties = (0.0, 0.0)
        self._next_tick = time.monotonic() + self._period
        return self._obs(), self._info()

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,) or not np.all((action >= 0.0) & (action <= 1.0)):  # NaN fails too
            raise ValueError(f"car action must be (left, right) PWM in [0, 1], got {action!r}")
        self._duties = (float(action[0]), float(action[1]))
        seq = self.client.send(*self._duties)
        time.sleep(max(0.0, self._next_tick - time.monotonic()))
        self._next_tick = max(self._next_tick + self._period, time.monotonic())
        self._reading = self.client.poll() or self._reading  # replies from the start of the period
        self.client.seq = seq  # the poll repeats this command's sequence number: a duplicate to the car
        self.client.send(*self._duties)
        deadline = time.monotonic() + min(self.reply_timeout, 0.25 * self._period)
        while (reading := self.client.poll()) is None and time.monotonic() < deadline:
            time.sleep(0.001)
        self._reading = reading or self._reading  # lost both ways: keep the newest we have
        return self._obs(), 0.0, False, False, self._info()

    def render(self) -> np.ndarray | None:
        """The sensor bar (lit = dark line under it) over the two PWM levels: what the car can tell us."""
        if self.render_mode != "rgb_array":
            return None
        image = np.full((120, 320, 3), 235, np.uint8)
        for i, bit in enumerate(self._obs()):
            image[15:55, 12 + 38 * i: 44 + 38 * i] = (250, 200, 0) if bit > 0.5 else (90, 90, 90)
        for row, duty in ((70, self._duties[0]), (95, self._duties[1])):
            image[row:row + 15, 12:308] = (200, 200, 200)
            image[row:row + 15, 12:12 + int(296 * duty)] = (40, 110, 220)
        return image

    def close(self) -> None:
        self.client.stop()
        self.client.close()

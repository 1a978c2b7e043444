"""The simulated car behind the UDP link: a car task running in real time, driven by the car's own firmware.

The server runs `link/firmware/main.py` -- the very code the ESP8266 runs -- against simulated motors
and sensors: the firmware's PWM writes set the task's action, and the task's photosensor observation is
what the firmware reads back. The task steps at its own rate (5 Hz) holding the latest duties, so the
watchdog, sequence filtering and counters under test are the car's, and success is judged by the task
exactly as in `stochact eval`. A finished episode is counted and a new one starts.
"""

from __future__ import annotations

import dataclasses
import socket
import threading
import time
from typing import Any

import gymnasium
import numpy as np

from stochact.link import BackgroundService, LinkError, check_positive, parse_address
from stochact.link.auth import CarKey
from stochact.link.firmware import main as firmware
from stochact.link.protocol import PWM_MAX

CAR_TASKS = ("stochact/DriveStraight-v0", "stochact/LineFollow-v0")


@dataclasses.dataclass
class CarSimConfig:
    """How the simulated car runs. Defaults are a real-time car on loopback."""

    task: str = "stochact/DriveStraight-v0"
    """Car task whose car and floor are simulated (and which judges each episode)."""
    listen: str = "127.0.0.1:4210"
    """HOST:PORT to bind; loopback unless told otherwise. Port 0 picks a free one."""
    seed: int | None = 0
    """Seed of the first episode (the car's motor mismatch and start); later episodes follow from it."""
    time_scale: float = 1.0
    """Simulated seconds per wall-clock second: finite and > 0. 1 is real time; tests run faster."""
    watchdog_s: float = 0.5
    """Motors stop when no valid command has arrived for this long (simulated seconds)."""
    render: bool = False
    """Make the task with render_mode="rgb_array", so `frame()` shows the car (for a window)."""

    def __post_init__(self) -> None:
        if self.task not in CAR_TASKS:
            raise LinkError(f"unknown car task {self.task!r}; car tasks: {', '.join(CAR_TASKS)}")
        parse_address(self.listen)  # fail early on a malformed address
        check_positive("time_scale", self.time_scale)
        check_positive("watchdog_s", self.watchdog_s)


class SimMotor:
    """Stands in for `machine.PWM`: remembers the duty the firmware wrote and when it last went to 0."""

    def __init__(self, clock):
        self._clock = clock
        self.value = 0
        self.stopped_at: float | None = None  # wall-clock time.monotonic() of the last change to 0

    def duty(self, value: int | None = None) -> int:
        if value is not None:
            if value == 0 and self.value != 0:
                self.stopped_at = self._clock()
            self.value = int(value)
        return self.value


@dataclasses.dataclass
class EpisodeRecord:
    """How one episode of the simulated car ended, as the task judged it."""

    steps: int
    success: bool
    failure: str | None
    info: dict[str, Any]


class CarSimServer(BackgroundService):
    """One simulated car on a UDP port. `serve()` blocks; `start()`/`close()` run it on a thread.

    `key` is the car's pairing key; None runs the unauthenticated version 1, for a bench test.
    """

    thread_name = "car-sim"

    def __init__(self, config: CarSimConfig, key: CarKey | None):
        super().__init__()
        self.config = config
        host, port = parse_address(config.listen)
        self.env = gymnasium.make(config.task, render_mode="rgb_array" if config.render else None)
        self.step_s = float(self.env.unwrapped.dt)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as err:
            self.sock.close()
            self.env.close()
            raise LinkError(f"cannot listen on {config.listen}: {err.strerror or err}") from None
        self.address: tuple[str, int] = self.sock.getsockname()
        self.lock = threading.Lock()
        """Held while the task steps; a test's scripted 'person watching the car' reads state under it."""
        self.episodes: list[EpisodeRecord] = []
        self._t0_ns = time.monotonic_ns()
        # The simulated clock is whole milliseconds, exact at any scale: a float clock would overflow to
        # inf, or stop telling 500 ms apart, at a large enough one, and then the watchdog never fires.
        self._scale_ratio = float(config.time_scale).as_integer_ratio()
        self.left = SimMotor(time.monotonic)
        self.right = SimMotor(time.monotonic)
        self._bits = 0
        self._episode_steps = 0
        self._next_seed = config.seed
        self._reset_episode()
        self.link = firmware.CarLink(
            self.sock, None if key is None else key.secret, self.left, self.right, lambda: self._bits,
            self._sim_ms, watchdog_ms=config.watchdog_s * 1000,
        )

    def _sim_ms(self) -> int:
        numerator, denominator = self._scale_ratio
        return (time.monotonic_ns() - self._t0_ns) * numerator // (denominator * 1_000_000)

    def _reset_episode(self) -> None:
        obs, _ = self.env.reset(seed=self._next_seed)
        self._next_seed = None  # later episodes continue the env's seeded stream
        self._episode_steps = 0
        self._bits = observation_bits(obs)

    @property
    def counters(self) -> dict[str, int]:
        """The firmware's datagram counters plus episode outcomes."""
        counts = dict(self.link.counters)
        counts["episodes"] = len(self.episodes)
        counts["successes"] = sum(e.success for e in self.episodes)
        return counts

    @property
    def duties(self) -> tuple[int, int]:
        return self.left.value, self.right.value

    def step_task(self) -> None:
        """Advance the task one step (dt) with the duties the firmware holds now."""
        with self.lock:
            action = np.array([self.left.value, self.right.value], dtype=np.float32) / PWM_MAX
            obs, _, terminated, truncated, info = self.env.step(action)
            self._episode_steps += 1
            self._bits = observation_bits(obs)
            if terminated or truncated:
                self.episodes.append(EpisodeRecord(
                    self._episode_steps, bool(info.get("is_success", False)), info.get("failure"), dict(info),
                ))
                self._reset_episode()

    def serve(self, duration: float | None = None) -> None:
        """Run until `close()` (or for `duration` wall-clock seconds)."""
        wall_step = self.step_s / self.config.time_scale
        end = None if duration is None else time.monotonic() + duration
        next_step = time.monotonic() + wall_step
        max_wait = min(wall_step / 4, 0.05)  # so close() is noticed promptly
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            wait = min(next_step - time.monotonic(), max_wait)
            if not self.link.stopped:  # wake at the watchdog's deadline, so it fires on time
                # Integer sim ms, compared before any float arithmetic: exact however large they grow.
                since_ms = self._sim_ms() - self.link.last_valid_ms
                due_ms = self.link.watchdog_ms - since_ms if since_ms < self.link.watchdog_ms else 0
                wait = min(wait, due_ms / 1000 / self.config.time_scale)
            self.link.poll(max(0.0, wait) * 1000)
            now = time.monotonic()
            if now >= next_step:
                self.step_task()
                next_step += wall_step
                if now - next_step > 5 * wall_step:  # fell far behind (machine busy): do not burst-step
                    next_step = now + wall_step

    def frame(self) -> np.ndarray | None:
        """The task's top-down picture now (None unless `config.render`)."""
        with self.lock:
            return self.env.render()

    def _release(self) -> None:
        self.sock.close()
        self.env.close()


def observation_bits(obs: np.ndarray) -> int:
    """Pack the task's 8 photosensor readings (sensor 0 first) into the byte the firmware sends."""
    bits = np.asarray(obs).reshape(-1) > 0.5
    return int(sum(1 << i for i, on in enumerate(bits[:8]) if on))

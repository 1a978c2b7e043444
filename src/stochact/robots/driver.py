"""The arm driver interface: what teleop and deployment need from an arm, and the safety every driver shares.

A driver moves the tool to Cartesian targets (mm, in the arm's own base frame), opens and closes its gripper and
reads back where the tool is. `ArmDriver` holds what is common to every arm: the workspace box, checked before any
motion command is sent; the commanded position that steps are added to; the emergency-stop latch; and the watchdog
that stops the arm when commands stop coming (the paper's arm was jogged at 5 Hz, so a silence of 0.5 s means the
program or its operator is gone). A subclass implements the underscored primitives for its arm.
"""

from __future__ import annotations

import abc
import dataclasses
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np

from stochact.robots import RobotError, WorkspaceError

Vector = Sequence[float] | np.ndarray


def _vector(value: Vector, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be 3 finite numbers (x, y, z mm), got {value!r}")
    return array


def format_mm(position: Vector) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in np.asarray(position, dtype=np.float64)) + ") mm"


@dataclasses.dataclass(frozen=True)
class Workspace:
    """The box (mm, arm base frame) the tool may be commanded into; every driver refuses targets outside it."""

    low: tuple[float, float, float]
    """Lowest x, y, z the tool may be sent to (mm)."""
    high: tuple[float, float, float]
    """Highest x, y, z (mm); each above the matching `low`."""

    def __post_init__(self) -> None:
        low, high = _vector(self.low, "workspace low"), _vector(self.high, "workspace high")
        if not np.all(low < high):
            raise ValueError(f"workspace low {format_mm(low)} must be below high {format_mm(high)} on every axis")
        object.__setattr__(self, "low", tuple(float(v) for v in low))
        object.__setattr__(self, "high", tuple(float(v) for v in high))

    def contains(self, position: Vector, tolerance: float = 1e-6) -> bool:
        p = np.asarray(position, dtype=np.float64)
        return bool(np.all(p >= np.asarray(self.low) - tolerance) and np.all(p <= np.asarray(self.high) + tolerance))

    def clip(self, position: Vector) -> np.ndarray:
        return np.clip(np.asarray(position, dtype=np.float64), self.low, self.high)

    def check(self, position: Vector, what: str = "target") -> np.ndarray:
        """`position` as an array, or WorkspaceError if it lies outside the box."""
        p = _vector(position, what)
        if not self.contains(p):
            raise WorkspaceError(
                f"{what} {format_mm(p)} is outside the workspace box {format_mm(self.low)} .. {format_mm(self.high)}; "
                "nothing was sent (widen the box with `stochact arm-calibrate` if the arm can safely go there)"
            )
        return p


@dataclasses.dataclass(frozen=True)
class ArmState:
    """What a driver reads back from its arm."""

    position: np.ndarray
    """(3,) measured tool position, mm, arm base frame."""
    commanded: np.ndarray
    """(3,) where the tool is being sent, mm."""
    gripper_closed: bool
    """The gripper's commanded state (neither the Dobot's gripper nor its suction cup reports its own)."""


class Watchdog:
    """Calls `expire()` once, from its own thread, when `feed()` has not been called for `timeout` seconds.

    It is armed by `feed()` and disarmed after it fires (or by `disarm()`), so an idle arm is stopped once,
    not over and over.
    """

    def __init__(self, timeout: float, expire: Callable[[], None]):
        if not np.isfinite(timeout) or timeout <= 0:
            raise ValueError(f"watchdog timeout must be a finite number of seconds > 0, got {timeout}")
        self.timeout, self._expire = float(timeout), expire
        self._lock = threading.Lock()
        self._deadline: float | None = None
        self._wake = threading.Event()
        self._closed = False
        self.fired = 0
        self._thread = threading.Thread(target=self._run, name="arm-watchdog", daemon=True)
        self._thread.start()

    def feed(self) -> None:
        with self._lock:
            self._deadline = time.monotonic() + self.timeout

    def disarm(self) -> None:
        with self._lock:
            self._deadline = None

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._closed:
            with self._lock:
                deadline = self._deadline
                due = deadline is not None and time.monotonic() >= deadline
                if due:
                    self._deadline = None
            if due:
                self.fired += 1
                self._expire()
            # Wake often enough that a stop lands within a tenth of the timeout of its deadline.
            self._wake.wait(self.timeout / 10)


class ArmDriver(abc.ABC):
    """An arm that stochact can jog: connect, home, read the state, move, grip, stop.

    Subclasses set `name` and implement `_home`, `_move_to`, `_set_gripper`, `_measure`, `_wait_step`, `_halt` and
    `_close`; the public methods add the workspace check, the emergency-stop latch and the watchdog around them.
    `period` is the control step (s of arm time) that `wait_step` waits out.
    """

    name: str = "arm"

    def __init__(self, workspace: Workspace, home_position: Vector, period: float, watchdog_s: float | None):
        self.workspace = workspace
        self.home_position = workspace.check(home_position, "home position")
        if not np.isfinite(period) or period <= 0:
            raise ValueError(f"control period must be a finite number of seconds > 0, got {period}")
        self.period = float(period)
        self.commanded = self.home_position.copy()
        self.gripper_closed = False
        self.stopped_by_emergency = False
        self.watchdog_stops = 0
        self._watchdog_fault: RobotError | None = None
        self._watchdog = Watchdog(watchdog_s, self._watchdog_expired) if watchdog_s is not None else None

    # -- the interface ------------------------------------------------------------------------------
    def home(self, gripper_closed: bool = False, seed: int | None = None) -> ArmState:
        """Stop, then bring the tool to `home_position` with the gripper as given; clears an emergency stop.
        A simulated arm also lays out its task from `seed`."""
        self._check_fault()
        self._halt()
        self.stopped_by_emergency = False
        self._home(gripper_closed, seed)
        self.commanded = self.home_position.copy()
        self.gripper_closed = bool(gripper_closed)
        return self.state()

    def move_to(self, target: Vector) -> None:
        """Send the tool towards `target` (mm); WorkspaceError, with nothing sent, if it lies outside the box."""
        self._check_fault()
        target = self.workspace.check(target)
        if self.stopped_by_emergency:
            raise RobotError(f"{self.name} is emergency-stopped; home it (reset the env) before moving again")
        self._feed()
        self._move_to(target)
        self.commanded = target

    def move_by(self, delta: Vector) -> None:
        """Move the commanded position by `delta` (mm)."""
        self.move_to(self.commanded + _vector(delta, "step"))

    def set_gripper(self, closed: bool) -> None:
        self._check_fault()
        if bool(closed) == self.gripper_closed:
            return
        if self.stopped_by_emergency:
            raise RobotError(f"{self.name} is emergency-stopped; home it (reset the env) before gripping again")
        self._feed()
        self._set_gripper(bool(closed))
        self.gripper_closed = bool(closed)

    def wait_step(self) -> None:
        """Let this control step's commands run to the end of the step (a real arm waits for the clock; a
        simulated one steps its physics)."""
        self._check_fault()
        self._wait_step()

    def state(self) -> ArmState:
        self._check_fault()
        return ArmState(self._measure(), self.commanded.copy(), self.gripper_closed)

    def stop(self) -> None:
        """Stop the tool where it is now and drop every command not yet executed."""
        if self._watchdog is not None:
            self._watchdog.disarm()
        self._halt()

    def emergency_stop(self) -> None:
        """`stop()`, then refuse motion until the next `home()`."""
        self.stopped_by_emergency = True
        self.stop()

    def close(self) -> None:
        """Stop the arm (as far as it still answers) and release it."""
        try:
            if self._watchdog is not None:
                self._watchdog.close()
            self.stop()
        except RobotError:
            pass  # it no longer answers: the error that got us here has already been reported
        finally:
            self._close()

    def outcome(self) -> tuple[bool, str | None, str | None] | None:
        """(success, failure, mode) of the task after the last step where the arm can judge it (a simulated task);
        None for a real arm, whose operator judges."""
        return None

    # -- safety machinery ----------------------------------------------------------------------------
    def _feed(self) -> None:
        if self._watchdog is not None:
            self._watchdog.feed()

    def _watchdog_expired(self) -> None:
        try:
            self._halt()
            self.watchdog_stops += 1
        except RobotError as err:  # raised again in the caller's thread on its next command
            self._watchdog_fault = err

    def _check_fault(self) -> None:
        if self._watchdog_fault is not None:
            fault, self._watchdog_fault = self._watchdog_fault, None
            raise fault

    # -- what each arm implements ------------------------------------------------------------------
    @abc.abstractmethod
    def _home(self, gripper_closed: bool, seed: int | None) -> None:
        """Bring the tool to `home_position` and the gripper to `gripper_closed`; return once there."""

    @abc.abstractmethod
    def _move_to(self, target: np.ndarray) -> None:
        """Send the tool towards `target` (already checked against the workspace)."""

    @abc.abstractmethod
    def _set_gripper(self, closed: bool) -> None:
        """Close or open the gripper."""

    @abc.abstractmethod
    def _measure(self) -> np.ndarray:
        """The tool's measured position (mm); raises ArmAlarm, with the arm stopped, on an alarm."""

    @abc.abstractmethod
    def _wait_step(self) -> None:
        """Return at the end of the current control step."""

    @abc.abstractmethod
    def _halt(self) -> None:
        """Stop motion now and clear queued commands; safe to call at any time, from any thread, repeatedly."""

    @abc.abstractmethod
    def _close(self) -> None:
        """Release the connection."""


"""The Dobot Magician over USB serial: the subset of Dobot's communication protocol that jogging needs.

Frames (Dobot Magician Communication Protocol, V1.1.x; multi-byte fields little-endian)::

    0xAA 0xAA | len | id | ctrl | params ... | checksum
    len = 2 + len(params); ctrl bit 0 = rw (1 set, 0 get), bit 1 = isQueued;
    checksum = (-(id + ctrl + sum(params))) & 0xFF, so the payload and the checksum sum to 0 mod 256.

The arm answers every frame with one of the same id; a queued command's answer carries its uint64 queue index.
Commands used: GetPose (10), alarms (20: get the bitmap, set = clear all), SetHOMECmd (31), the suction cup (62)
and gripper (63), SetPTPCoordinateParams (81), SetPTPCommonParams (83), SetPTPCmd (84, queued), the queue's start
(240), force stop (242), clear (245) and current index (246). Each step queues one linear PTP move to an absolute
target, so a lost or late step never accumulates into drift.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import struct
import threading
import time
from typing import Literal

import numpy as np

from stochact.robots import ArmAlarm, RobotError, require
from stochact.robots.driver import ArmDriver, Vector, Workspace, format_mm

HEADER = b"\xaa\xaa"
RW, QUEUED = 0x01, 0x02

GET_POSE = 10
ALARMS = 20
SET_HOME_CMD = 31
SUCTION_CUP = 62
GRIPPER = 63
PTP_COORDINATE_PARAMS = 81
PTP_COMMON_PARAMS = 83
PTP_CMD = 84
QUEUE_START = 240
QUEUE_FORCE_STOP = 242
QUEUE_CLEAR = 245
QUEUE_CURRENT_INDEX = 246

PTP_MOVJ_XYZ = 1
"""Joint-interpolated move to a Cartesian target: used for the long move home."""
PTP_MOVL_XYZ = 2
"""Straight-line move to a Cartesian target: used for every control step."""

ALARM_NAMES = {
    0x00: ("reset", "the arm was reset; restart the session"),
    0x10: ("plan singularity", "the target is at a singular pose; shrink the workspace box"),
    0x11: ("target out of reach", "shrink the workspace box to what the arm reaches"),
    0x12: ("target beyond a joint limit", "shrink the workspace box"),
    0x20: ("motion singularity", "shrink the workspace box"),
    0x21: ("path out of reach", "shrink the workspace box"),
    0x22: ("path beyond a joint limit", "shrink the workspace box"),
    **{0x30 + j: (f"joint {j + 1} over speed", "lower speed_mm_s") for j in range(4)},
    **{0x40 + 2 * j: (f"joint {j + 1} at its positive limit", "move it back by hand (unlock button) and home") for j in range(4)},
    **{0x41 + 2 * j: (f"joint {j + 1} at its negative limit", "move it back by hand (unlock button) and home") for j in range(4)},
    0x48: ("arms stretched to their limit", "move them back by hand (unlock button)"),
    0x49: ("arms folded to their limit", "move them back by hand (unlock button)"),
    **{0x50 + j: (f"joint {j + 1} lost steps", "re-home the arm (rehome=True, about 20 s)") for j in range(4)},
}
"""Alarm codes (bit index in GetAlarmsState's bitmap), after Dobot's alarm description; others are named by code."""


# ------------------------------------------------------------------------------------------- framing
def checksum(payload: bytes) -> int:
    return (-sum(payload)) & 0xFF


def pack(cmd_id: int, ctrl: int, params: bytes = b"") -> bytes:
    """One frame, ready for the wire."""
    if len(params) > 253:
        raise ValueError(f"Dobot frame params hold at most 253 bytes, got {len(params)}")
    payload = bytes((cmd_id, ctrl)) + params
    return HEADER + bytes((len(payload),)) + payload + bytes((checksum(payload),))


@dataclasses.dataclass(frozen=True)
class Frame:
    cmd_id: int
    ctrl: int
    params: bytes


class FrameReader:
    """Assembles frames from a byte stream, skipping bytes that do not start a valid frame (counted in `garbage`)."""

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.garbage = 0

    def feed(self, data: bytes) -> list[Frame]:
        self._buffer += data
        frames = []
        while True:
            start = self._buffer.find(HEADER)
            if start < 0:  # keep a trailing 0xAA: it may be the header's first byte
                keep = 1 if self._buffer.endswith(HEADER[:1]) else 0
                self.garbage += len(self._buffer) - keep
                del self._buffer[: len(self._buffer) - keep]
                return frames
            self.garbage += start
            del self._buffer[:start]
            if len(self._buffer) < 3:
                return frames
            length = self._buffer[2]
            end = 3 + length + 1
            if length < 2:
                self._skip()
                continue
            if len(self._buffer) < end:
                return frames
            payload = bytes(self._buffer[3 : 3 + length])
            if checksum(payload) != self._buffer[end - 1]:
                self._skip()
                continue
            frames.append(Frame(payload[0], payload[1], payload[2:]))
            del self._buffer[:end]

    def _skip(self) -> None:
        self.garbage += 1
        del self._buffer[:1]


def alarm_codes(bitmap: bytes) -> list[int]:
    """The set bits of GetAlarmsState's bitmap: bit `code % 8` of byte `code // 8`."""
    return [8 * i + bit for i, byte in enumerate(bitmap) for bit in range(8) if byte >> bit & 1]


def describe_alarms(codes: list[int]) -> str:
    parts = []
    for code in codes:
        what, fix = ALARM_NAMES.get(code, (f"alarm 0x{code:02X}", "see Dobot's alarm list"))
        parts.append(f"0x{code:02X} {what} ({fix})")
    return "; ".join(parts)


# -------------------------------------------------------------------------------------------- driver
DEFAULT_WORKSPACE = Workspace(low=(180.0, -100.0, -20.0), high=(290.0, 100.0, 80.0))
"""A box well inside the Magician's reach (radius 320 mm) in front of its base; calibrate your own."""
DEFAULT_HOME = (235.0, 0.0, 40.0)


@dataclasses.dataclass
class DobotConfig:
    """How the Magician is driven. The defaults suit jogging 10 mm steps at 5 Hz."""

    port: str
    """Serial device, e.g. /dev/ttyUSB0 (Linux), /dev/cu.SLAB_USBtoUART (macOS), COM3 (Windows)."""
    baudrate: int = 115200
    """The Magician's fixed rate."""
    end_effector: Literal["gripper", "suction_cup"] = "gripper"
    """What the gripper action drives: the pneumatic gripper or the suction cup (both on the same pump)."""
    speed_mm_s: float = 100.0
    """Linear speed of PTP moves: a 10 mm step takes about 0.1 s of the 0.2 s control period."""
    acceleration_mm_s2: float = 400.0
    reply_timeout_s: float = 0.5
    """How long to wait for the arm's answer to one frame before calling it silent."""
    watchdog_s: float = 0.5
    """Stop the arm when no motion command came for this long."""
    settle_s: float = 0.1
    """After a control period ends, how much longer to wait for that step's move to finish before reading the pose."""
    time_scale: float = 1.0
    """Run the control clock this much faster than real time (a simulated arm in tests; a real arm needs 1)."""
    rehome: bool = False
    """Run the Magician's homing routine (about 20 s) on connect: needed after lost steps or a power cycle."""

    def __post_init__(self) -> None:
        if not isinstance(self.port, str) or not self.port:
            raise ValueError(f"port must name a serial device such as /dev/ttyUSB0, got {self.port!r}")
        if self.end_effector not in ("gripper", "suction_cup"):
            raise ValueError(f"end_effector must be 'gripper' or 'suction_cup', got {self.end_effector!r}")
        for name in ("speed_mm_s", "acceleration_mm_s2", "reply_timeout_s", "watchdog_s", "time_scale"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not isinstance(self.settle_s, (int, float)) or not np.isfinite(self.settle_s) or self.settle_s < 0:
            raise ValueError(f"settle_s must be a finite number >= 0, got {self.settle_s!r}")


def open_error(port: str, err: Exception) -> str:
    """A one-line reason why `port` did not open, with the fix."""
    number = getattr(err, "errno", None)
    if number == errno.ENOENT or not os.path.exists(port):
        return (f"no serial device {port}: is the Dobot plugged in and switched on? (`ls /dev/ttyUSB* /dev/ttyACM*` "
                "lists the candidates)")
    if number in (errno.EACCES, errno.EPERM) or isinstance(err, PermissionError):
        return (f"permission denied opening {port}: add yourself to its group (`sudo usermod -aG dialout $USER`, "
                "then log out and in again)")
    if number in (errno.EBUSY, errno.EAGAIN) or "lock" in str(err).lower():
        return f"{port} is busy: another program (DobotStudio, another stochact) has it open; close that first"
    return f"cannot open {port}: {err}"


class DobotMagician(ArmDriver):
    """A Dobot Magician on `config.port`; opens and checks the connection on construction."""

    name = "Dobot Magician"

    def __init__(self, config: DobotConfig, workspace: Workspace = DEFAULT_WORKSPACE,
                 home_position: Vector = DEFAULT_HOME):
        serial = require("serial", "pyserial")
        self.config = config
        self._lock = threading.RLock()  # one request/answer at a time: the watchdog thread talks too
        self._reader = FrameReader()
        self._last_index = 0
        self._next_tick: float | None = None
        try:
            self._serial = serial.Serial(config.port, config.baudrate, timeout=0.01, write_timeout=1.0,
                                         exclusive=True)
        except (serial.SerialException, OSError) as err:
            raise RobotError(open_error(config.port, err)) from None
        super().__init__(workspace, home_position, 0.2 / config.time_scale, config.watchdog_s)
        try:
            self._connect()
        except BaseException:
            self.close()
            raise

    # -- talking to the arm ------------------------------------------------------------------------
    def _request(self, cmd_id: int, ctrl: int = 0, params: bytes = b"") -> bytes:
        """Send one frame and return the params of the arm's answer to it."""
        with self._lock:
            try:
                self._serial.reset_input_buffer()  # a late answer to an earlier frame must not be taken for this one
                self._serial.write(pack(cmd_id, ctrl, params))
                deadline = time.monotonic() + self.config.reply_timeout_s
                garbage = self._reader.garbage
                while time.monotonic() < deadline:
                    for frame in self._reader.feed(self._serial.read(max(1, self._serial.in_waiting))):
                        if frame.cmd_id == cmd_id:
                            return frame.params
            except OSError as err:  # pyserial's SerialException is an OSError: the device went away
                raise RobotError(f"{self.name} on {self.config.port}: the connection failed ({err}); check the "
                                 "USB cable and power") from None
            if self._reader.garbage > garbage:
                raise RobotError(f"{self.config.port} answers garbage, not the Dobot protocol (command {cmd_id}): is "
                                 "it a Dobot Magician, at 115200 baud, and not in another program's hands?")
            raise RobotError(f"{self.name} on {self.config.port} stopped answering (no reply to command {cmd_id} "
                             f"within {self.config.reply_timeout_s} s); check the cable and power, then restart")

    def _queue(self, cmd_id: int, params: bytes) -> int:
        answer = self._request(cmd_id, RW | QUEUED, params)
        if len(answer) < 8:
            raise RobotError(f"{self.config.port}: queued command {cmd_id} answered {answer.hex()!r}, not a queue index")
        self._last_index = struct.unpack_from("<Q", answer)[0]
        return self._last_index

    def _pose(self) -> np.ndarray:
        answer = self._request(GET_POSE)
        if len(answer) < 32:
            raise RobotError(f"{self.config.port}: GetPose answered {len(answer)} bytes, not 32; is it a Magician?")
        return np.array(struct.unpack_from("<3f", answer), dtype=np.float64)

    def _current_index(self) -> int:
        answer = self._request(QUEUE_CURRENT_INDEX)
        return struct.unpack_from("<Q", answer.ljust(8, b"\0"))[0]

    def alarms(self) -> list[int]:
        """Codes of the alarms active now (bit indices of the arm's alarm bitmap)."""
        return alarm_codes(self._request(ALARMS))

    def _raise_on_alarm(self) -> None:
        codes = self.alarms()
        if codes:
            self._halt()
            raise ArmAlarm(f"{self.name} alarm, arm stopped: {describe_alarms(codes)}")

    # -- ArmDriver ---------------------------------------------------------------------------------
    def _connect(self) -> None:
        self._pose()  # the first answer: is anybody there, speaking Dobot?
        self._request(ALARMS, RW)  # clear what a previous session left; whatever persists is real
        self._raise_on_alarm()
        self._halt()
        c = self.config
        self._request(PTP_COORDINATE_PARAMS, RW, struct.pack("<4f", c.speed_mm_s, c.speed_mm_s,
                                                             c.acceleration_mm_s2, c.acceleration_mm_s2))
        self._request(PTP_COMMON_PARAMS, RW, struct.pack("<2f", 100.0, 100.0))
        if c.rehome:
            self._wait_for(self._queue(SET_HOME_CMD, struct.pack("<I", 0)), None, timeout=60.0 / c.time_scale)

    def _home(self, gripper_closed: bool, seed: int | None) -> None:
        distance = float(np.linalg.norm(self._pose() - self.home_position))
        self._queue(PTP_CMD, struct.pack("<B4f", PTP_MOVJ_XYZ, *self.home_position, 0.0))
        index = self._queue(*self._gripper_command(gripper_closed))
        timeout = (3.0 * distance / self.config.speed_mm_s + 5.0) / self.config.time_scale
        self._wait_for(index, self.home_position, timeout)
        self._next_tick = time.monotonic() + self.period

    def _move_to(self, target: np.ndarray) -> None:
        self._queue(PTP_CMD, struct.pack("<B4f", PTP_MOVL_XYZ, *target, 0.0))

    def _gripper_command(self, closed: bool) -> tuple[int, bytes]:
        cmd_id = GRIPPER if self.config.end_effector == "gripper" else SUCTION_CUP
        return cmd_id, bytes((1, int(closed)))  # (enable the end effector, grip / suck)

    def _set_gripper(self, closed: bool) -> None:
        self._queue(*self._gripper_command(closed))

    def _measure(self) -> np.ndarray:
        pose = self._pose()
        self._raise_on_alarm()
        return pose

    def _wait_step(self) -> None:
        now = time.monotonic()
        tick = self._next_tick if self._next_tick is not None else now + self.period
        time.sleep(max(0.0, tick - now))
        self._next_tick = max(tick + self.period, time.monotonic())
        settle = time.monotonic() + self.config.settle_s / self.config.time_scale
        while not self._done(self._last_index, self.commanded) and time.monotonic() < settle:
            time.sleep(0.005)

    def _done(self, index: int, target: np.ndarray | None) -> bool:
        """Whether the queue has executed `index` and (for a move) the tool stands within 1 mm of `target`."""
        if self._current_index() < index:
            return False
        return target is None or float(np.abs(self._pose() - target).max()) <= 1.0

    def _wait_for(self, index: int, target: np.ndarray | None, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not self._done(index, target):
            self._raise_on_alarm()
            if time.monotonic() > deadline:
                self._halt()
                where = f" (tool at {format_mm(self._pose())})" if target is not None else ""
                raise RobotError(f"{self.name} did not finish its move within {timeout:.0f} s{where}; stopped it")
            time.sleep(0.02)

    def _halt(self) -> None:
        with self._lock:
            self._request(QUEUE_FORCE_STOP, RW)
            self._request(QUEUE_CLEAR, RW)
            self._request(QUEUE_START, RW)  # an empty running queue holds still and takes the next move at once
            self._last_index = 0
            if self._serial.is_open:
                self.commanded = self.workspace.clip(self._pose())

    def _close(self) -> None:
        self._serial.close()


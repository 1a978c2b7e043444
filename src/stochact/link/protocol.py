"""The car's UDP wire format (driver side). The byte layout is documented in docs/car-protocol.md.

Two fixed-size datagrams, both little-endian and ending in a CRC-8 of the bytes before it:

    Command  (driver -> car, 9 bytes):  magic 0x5A | kind 0x01 | seq u16 | left u16 | right u16 | crc
    Sensors  (car -> driver, 9 bytes):  magic 0x5A | kind 0x02 | seq u16 | ack u16 | bits u8 | flags u8 | crc

PWM is the ESP8266's 10-bit duty (0..1023) so the firmware writes it to `machine.PWM.duty` as is.
The firmware (`link/firmware/main.py`) carries its own copy of this format, since MicroPython
cannot import this module; `tests/link/test_link_protocol.py` checks the two agree byte for byte.
"""

from __future__ import annotations

import dataclasses
import enum
import struct

MAGIC = 0x5A
KIND_COMMAND = 0x01
KIND_SENSORS = 0x02
PWM_MAX = 1023
"""Full scale of the ESP8266's `machine.PWM.duty` (10 bits)."""
SEQ_MODULUS = 1 << 16

_COMMAND = struct.Struct("<BBHHH")  # magic, kind, seq, left, right  (+ crc byte)
_SENSORS = struct.Struct("<BBHHBB")  # magic, kind, seq, ack, bits, flags  (+ crc byte)
COMMAND_SIZE = _COMMAND.size + 1  # 9
SENSORS_SIZE = _SENSORS.size + 1  # 9
MAX_DATAGRAM = 64
"""Receive buffer size: anything longer than a known datagram is 'oversized', whatever it holds."""

FLAG_WATCHDOG = 0x01
"""Sensors flag: the car's watchdog stopped its motors since its previous reply (a gap of over 0.5 s)."""


class DropReason(enum.Enum):
    """Why a received datagram was not used. Counters are keyed by these."""

    OVERSIZED = "oversized"
    MALFORMED = "malformed"  # wrong length, magic or kind
    CHECKSUM = "checksum"
    DUPLICATE = "duplicate"
    STALE = "stale"  # older than one already used: late or reordered


class DecodeError(ValueError):
    """A datagram that is not a valid message of the expected kind."""

    def __init__(self, reason: DropReason, detail: str):
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS (poly 0x07, init 0): catches every 1- and 2-bit error and bursts up to 8 bits."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


@dataclasses.dataclass(frozen=True)
class Command:
    """A motor command. `left`/`right` are duty in 0..PWM_MAX."""

    seq: int
    left: int
    right: int

    def __post_init__(self):
        if not 0 <= self.seq < SEQ_MODULUS:
            raise ValueError(f"seq must be in [0, {SEQ_MODULUS}), got {self.seq}")
        for name in ("left", "right"):
            value = getattr(self, name)
            if not 0 <= value <= PWM_MAX:
                raise ValueError(f"{name} PWM must be in [0, {PWM_MAX}], got {value}")


@dataclasses.dataclass(frozen=True)
class Sensors:
    """A sensor reading. Bit i of `bits` is photosensor i (0 = leftmost); `ack` = last command applied."""

    seq: int
    ack: int
    bits: int
    flags: int = 0

    @property
    def watchdog_stopped(self) -> bool:
        return bool(self.flags & FLAG_WATCHDOG)

    def bit_list(self, n: int = 8) -> list[int]:
        """The sensor bits as a list, sensor 0 first."""
        return [(self.bits >> i) & 1 for i in range(n)]


def _seal(payload: bytes) -> bytes:
    return payload + bytes([crc8(payload)])


def encode_command(command: Command) -> bytes:
    return _seal(_COMMAND.pack(MAGIC, KIND_COMMAND, command.seq, command.left, command.right))


def encode_sensors(sensors: Sensors) -> bytes:
    return _seal(_SENSORS.pack(MAGIC, KIND_SENSORS, sensors.seq, sensors.ack, sensors.bits, sensors.flags))


def _check_frame(data: bytes, size: int, kind: int) -> None:
    if len(data) > size:
        raise DecodeError(DropReason.OVERSIZED, f"{len(data)} bytes, expected {size}")
    if len(data) != size:
        raise DecodeError(DropReason.MALFORMED, f"{len(data)} bytes, expected {size}")
    if data[0] != MAGIC or data[1] != kind:
        raise DecodeError(DropReason.MALFORMED, f"header {data[0]:#04x} {data[1]:#04x}")
    if crc8(data[:-1]) != data[-1]:
        raise DecodeError(DropReason.CHECKSUM, f"crc {data[-1]:#04x} != {crc8(data[:-1]):#04x}")


def decode_command(data: bytes) -> Command:
    _check_frame(data, COMMAND_SIZE, KIND_COMMAND)
    _, _, seq, left, right = _COMMAND.unpack(data[:-1])
    if left > PWM_MAX or right > PWM_MAX:
        raise DecodeError(DropReason.MALFORMED, f"PWM ({left}, {right}) above {PWM_MAX}")
    return Command(seq, left, right)


def decode_sensors(data: bytes) -> Sensors:
    _check_frame(data, SENSORS_SIZE, KIND_SENSORS)
    _, _, seq, ack, bits, flags = _SENSORS.unpack(data[:-1])
    return Sensors(seq, ack, bits, flags)


def seq_newer(seq: int, last: int | None) -> bool:
    """Serial-number order (RFC 1982) on u16: `seq` is newer if it is ahead of `last` by 1..32767."""
    return last is None or 0 < (seq - last) % SEQ_MODULUS < SEQ_MODULUS // 2


def classify_seq(seq: int, last: int | None) -> DropReason | None:
    """None if `seq` should be used; else why not (same rule as the firmware)."""
    if last is None or seq_newer(seq, last):
        return None
    return DropReason.DUPLICATE if seq == last else DropReason.STALE


def pwm_to_duty(value: float) -> int:
    """Normalised PWM in [0, 1] (the car tasks' action) -> 10-bit duty."""
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise ValueError(f"normalised PWM must be in [0, 1], got {value}")
    return round(value * PWM_MAX)

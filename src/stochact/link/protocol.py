"""The car's UDP wire format (driver side). The byte layout is documented in docs/car-protocol.md.

Version 2, the default, is authenticated: a handshake agrees a session, then every datagram names the
session (the car's nonce) and ends in a tag, HMAC-SHA256 truncated to 16 bytes (`stochact.link.auth`).
The car's Welcome is a challenge: the session starts when the driver's first command sealed in it (a
tag over both nonces) reaches the car.

    Hello    (driver -> car, 26 bytes): 0x5A | 0x21 | driver nonce 8 | tag 16
    Welcome  (car -> driver, 34 bytes): 0x5A | 0x22 | car nonce 8 | driver nonce 8 | tag 16
    Command  (driver -> car, 34 bytes): 0x5A | 0x23 | car nonce 8 | seq u32 | left u16 | right u16 | tag 16
    Sensors  (car -> driver, 36 bytes): 0x5A | 0x24 | car nonce 8 | seq u32 | ack u32 | bits u8 | flags u8 | tag 16

(magic, then kind). Hello and Welcome are tagged over the bytes before the tag; Command and Sensors
over the driver nonce followed by those bytes.

Version 1, the legacy format kept for bench tests (`--insecure`), has no authentication; its two
datagrams end in a CRC-8 of the bytes before it:

    Command  (driver -> car, 9 bytes):  magic 0x5A | kind 0x01 | seq u16 | left u16 | right u16 | crc
    Sensors  (car -> driver, 9 bytes):  magic 0x5A | kind 0x02 | seq u16 | ack u16 | bits u8 | flags u8 | crc

All little-endian. The high nibble of the kind byte is the version (0 in version 1, which predates
it). PWM is the ESP8266's 10-bit duty (0..1023) so the firmware writes it to `machine.PWM.duty` as is.
The car's half of each exchange lives in the firmware (`link/firmware/main.py`), since MicroPython
cannot import this module; `tests/link/test_link_protocol.py` checks the two agree byte for byte.
"""

from __future__ import annotations

import dataclasses
import enum
import struct

from stochact.link.auth import NONCE_SIZE, TAG_SIZE, CarKey

MAGIC = 0x5A
KIND_COMMAND = 0x01
KIND_SENSORS = 0x02
LEGACY_KINDS = (KIND_COMMAND, KIND_SENSORS)
"""Version 1's kinds: refused as 'unauthenticated' wherever version 2 is spoken."""
KIND_HELLO = 0x21
KIND_WELCOME = 0x22
KIND_COMMAND_V2 = 0x23
KIND_SENSORS_V2 = 0x24
PWM_MAX = 1023
"""Full scale of the ESP8266's `machine.PWM.duty` (10 bits)."""
SEQ_MODULUS = 1 << 16
"""Version 1's u16 sequence numbers wrap; version 2's u32 ones never do within a session."""
SESSION_SEQ_LIMIT = 1 << 32
"""Version 2's seq is u32: 13 years of commands at 10 a second before a session would run out."""

_COMMAND = struct.Struct("<BBHHH")  # magic, kind, seq, left, right  (+ crc byte)
_SENSORS = struct.Struct("<BBHHBB")  # magic, kind, seq, ack, bits, flags  (+ crc byte)
COMMAND_SIZE = _COMMAND.size + 1  # 9
SENSORS_SIZE = _SENSORS.size + 1  # 9
_HELLO = struct.Struct(f"<BB{NONCE_SIZE}s")  # magic, kind, driver nonce  (+ tag)
_WELCOME = struct.Struct(f"<BB{NONCE_SIZE}s{NONCE_SIZE}s")  # magic, kind, car nonce, driver nonce  (+ tag)
_COMMAND_V2 = struct.Struct(f"<BB{NONCE_SIZE}sIHH")  # magic, kind, car nonce, seq, left, right  (+ tag)
_SENSORS_V2 = struct.Struct(f"<BB{NONCE_SIZE}sIIBB")  # magic, kind, car nonce, seq, ack, bits, flags  (+ tag)
HELLO_SIZE = _HELLO.size + TAG_SIZE  # 26
WELCOME_SIZE = _WELCOME.size + TAG_SIZE  # 34
COMMAND_V2_SIZE = _COMMAND_V2.size + TAG_SIZE  # 34
SENSORS_V2_SIZE = _SENSORS_V2.size + TAG_SIZE  # 36
SESSION_FIELD = slice(2, 2 + NONCE_SIZE)
"""Where a version-2 command or reading names its session (the car's nonce)."""
MAX_DATAGRAM = 64
"""Receive buffer size: anything longer than a known datagram is 'oversized', whatever it holds."""

FLAG_WATCHDOG = 0x01
"""Sensors flag: the car's watchdog stopped its motors since its previous reply (a gap of over 0.5 s)."""


class DropReason(enum.Enum):
    """Why a received datagram was not used. Counters are keyed by these."""

    OVERSIZED = "oversized"
    MALFORMED = "malformed"  # wrong length, magic or kind
    CHECKSUM = "checksum"  # version 1's CRC
    UNAUTHENTICATED = "unauthenticated"  # a version-1 datagram where version 2 is spoken
    REPLAY = "replay"  # names a session other than the current one: a capture from before a reboot
    BAD_MAC = "bad_mac"  # forged, sealed with another key, or damaged on the way
    THROTTLED = "throttled"  # a hello beyond the car's rate limit (the car only)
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
        if not 0 <= self.seq < SESSION_SEQ_LIMIT:
            raise ValueError(f"seq must be in [0, {SESSION_SEQ_LIMIT}), got {self.seq}")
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
    if command.seq >= SEQ_MODULUS:
        raise ValueError(f"version 1 seq must be in [0, {SEQ_MODULUS}), got {command.seq}")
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


def seq_newer(seq: int, last: int | None, wraps: bool = True) -> bool:
    """Version 1 (`wraps`): serial-number order (RFC 1982) on u16, newer = ahead by 1..32767.

    Version 2: plain order, so no datagram of a session ever comes round as new again.
    """
    if last is None:
        return True
    return 0 < (seq - last) % SEQ_MODULUS < SEQ_MODULUS // 2 if wraps else seq > last


def classify_seq(seq: int, last: int | None, wraps: bool = True) -> DropReason | None:
    """None if `seq` should be used; else why not (same rule as the firmware)."""
    if seq_newer(seq, last, wraps):
        return None
    return DropReason.DUPLICATE if seq == last else DropReason.STALE


def encode_hello(key: CarKey, driver_nonce: bytes) -> bytes:
    """The driver's opening: the car answers a valid one with a Welcome, its challenge."""
    body = _HELLO.pack(MAGIC, KIND_HELLO, driver_nonce)
    return body + key.tag(body)


def _check_sealed(data: bytes, size: int, kind: int) -> None:
    if len(data) > size:
        raise DecodeError(DropReason.OVERSIZED, f"{len(data)} bytes, expected {size}")
    if len(data) >= 2 and data[0] == MAGIC and data[1] in LEGACY_KINDS:
        raise DecodeError(DropReason.UNAUTHENTICATED, "a version-1 datagram, which has no authentication")
    if len(data) != size:
        raise DecodeError(DropReason.MALFORMED, f"{len(data)} bytes, expected {size}")
    if data[0] != MAGIC or data[1] != kind:
        raise DecodeError(DropReason.MALFORMED, f"header {data[0]:#04x} {data[1]:#04x}")


def decode_welcome(key: CarKey, data: bytes, driver_nonce: bytes) -> bytes:
    """The car's fresh nonce from its Welcome to our Hello with `driver_nonce`: a command sealed with it
    answers the challenge and opens the session."""
    _check_sealed(data, WELCOME_SIZE, KIND_WELCOME)
    if not key.verify(data[:-TAG_SIZE], data[-TAG_SIZE:]):
        raise DecodeError(DropReason.BAD_MAC, "welcome tag does not verify with this key")
    _, _, car_nonce, echoed = _WELCOME.unpack(data[:-TAG_SIZE])
    if echoed != driver_nonce:
        raise DecodeError(DropReason.REPLAY, "welcome answers another hello")
    return car_nonce


@dataclasses.dataclass(frozen=True)
class Session:
    """What one handshake agreed. Both nonces go into every tag, so no datagram of another session,
    before a reboot of either side, verifies in this one; the car's nonce names the session in clear."""

    key: CarKey
    car_nonce: bytes
    driver_nonce: bytes

    def seal_command(self, command: Command) -> bytes:
        body = _COMMAND_V2.pack(MAGIC, KIND_COMMAND_V2, self.car_nonce, command.seq, command.left, command.right)
        return body + self.key.tag(self.driver_nonce + body)

    def open_sensors(self, data: bytes) -> Sensors:
        _check_sealed(data, SENSORS_V2_SIZE, KIND_SENSORS_V2)
        if data[SESSION_FIELD] != self.car_nonce:
            raise DecodeError(DropReason.REPLAY, "reading of another session")
        if not self.key.verify(self.driver_nonce + data[:-TAG_SIZE], data[-TAG_SIZE:]):
            raise DecodeError(DropReason.BAD_MAC, "reading tag does not verify")
        _, _, _, seq, ack, bits, flags = _SENSORS_V2.unpack(data[:-TAG_SIZE])
        return Sensors(seq, ack, bits, flags)


def pwm_to_duty(value: float) -> int:
    """Normalised PWM in [0, 1] (the car tasks' action) -> 10-bit duty."""
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise ValueError(f"normalised PWM must be in [0, 1], got {value}")
    return round(value * PWM_MAX)

"""A UDP proxy that damages traffic between a driver and a car: loss, reordering, duplicates, garbage,
and the attacks of someone on the same network: forged, replayed and bit-flipped datagrams.

    driver  <->  FaultProxy(listen)  <->  car(upstream)

The driver talks to the proxy's address as if it were the car; the proxy relays each datagram and, per
direction, drops it, sends it twice, holds it back until the next one has gone (reordering; a held
datagram that sees no successor is released after `hold_s`), or slips in a junk datagram (random bytes,
a good header with a bad checksum or tag, or an oversized one). As an attacker it slips in a forgery
(the datagram's header and session with the rest random: a tag nobody without the key could compute),
a copy with one bit flipped, or a replay of any datagram it has seen, this session or an earlier one;
what it has seen is `captured`. Seeded, so a failing test repeats.
"""

from __future__ import annotations

import collections
import dataclasses
import selectors
import socket
import time

import numpy as np

from stochact.link import BackgroundService, LinkError, parse_address
from stochact.link.protocol import (
    COMMAND_V2_SIZE,
    KIND_COMMAND_V2,
    KIND_SENSORS_V2,
    MAGIC,
    SENSORS_V2_SIZE,
    SESSION_FIELD,
)

CAPTURE_SIZE = 1024
"""Datagrams the proxy keeps per direction, to replay and for tests to inspect."""
DIRECTIONS = ("to_car", "to_driver")


@dataclasses.dataclass(frozen=True)
class FaultConfig:
    """Per-datagram fault probabilities, applied independently to each direction."""

    loss: float = 0.3
    duplicate: float = 0.1
    reorder: float = 0.2
    garbage: float = 0.1
    """Chance that a junk datagram is sent just before a relayed one."""
    forge: float = 0.0
    """Chance that a forgery of a relayed datagram (its header and session, the rest random) goes first."""
    bitflip: float = 0.0
    """Chance that a copy of a relayed datagram with one random bit flipped goes first."""
    replay: float = 0.0
    """Chance that a datagram captured earlier, from any session, is sent again before a relayed one."""
    hold_s: float = 0.05
    """Longest a reordered datagram waits for a successor (wall-clock seconds)."""

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "garbage", "forge", "bitflip", "replay"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"FaultConfig.{name} must be a probability in [0, 1], got {value}")
        if not self.hold_s > 0:
            raise ValueError(f"FaultConfig.hold_s must be > 0 s, got {self.hold_s}")


class _Direction:
    """Faults for one direction of traffic; `send` is where relayed datagrams go out."""

    def __init__(self, name: str, kind: int, config: FaultConfig, rng: np.random.Generator, counters):
        self.name, self.kind, self.config, self.rng, self.counters = name, kind, config, rng, counters
        self.held: tuple[bytes, float] | None = None
        self.captured: collections.deque[bytes] = collections.deque(maxlen=CAPTURE_SIZE)

    def relay(self, data: bytes, send) -> None:
        c, rng = self.config, self.rng
        self.counters[f"{self.name}/in"] += 1
        injections = (
            (c.garbage, "garbage", self._junk),
            (c.forge, "forged", lambda: self._forge(data)),
            (c.bitflip, "bitflipped", lambda: self._flip(data)),
            (c.replay, "replayed", self._replay),
        )
        for chance, counter, make in injections:
            if chance and rng.random() < chance and (injected := make()) is not None:
                send(injected)
                self.counters[f"{self.name}/{counter}"] += 1
        self.captured.append(data)
        if rng.random() < c.loss:
            self.counters[f"{self.name}/lost"] += 1
            return
        copies = 2 if rng.random() < c.duplicate else 1
        self.counters[f"{self.name}/duplicated"] += copies - 1
        if self.held is None and rng.random() < c.reorder:
            self.held = (data, time.monotonic())  # goes out after the next datagram
            self.counters[f"{self.name}/reordered"] += 1
            return
        for _ in range(copies):
            send(data)
        self.flush(send, force=True)

    def flush(self, send, force: bool = False) -> None:
        if self.held is not None and (force or time.monotonic() - self.held[1] >= self.config.hold_s):
            send(self.held[0])
            self.held = None

    def _junk(self) -> bytes:
        rng = self.rng
        choice = rng.integers(3)
        if choice == 0:  # random bytes, random length
            return rng.bytes(int(rng.integers(1, 40)))
        if choice == 1:  # right header and size, random content: exercises the tag, not the length check
            size = COMMAND_V2_SIZE if self.kind == KIND_COMMAND_V2 else SENSORS_V2_SIZE
            return self._forge(self.captured[-1] if self.captured else bytes([MAGIC, self.kind]) + bytes(size - 2))
        return bytes([MAGIC, self.kind]) + rng.bytes(int(rng.integers(100, 1400)))  # oversized

    def _forge(self, data: bytes) -> bytes:
        """`data`'s header and session with the rest random: only the tag can tell it from the real one."""
        kept = max(0, min(len(data) - 1, SESSION_FIELD.stop))  # at least the last byte (tag or CRC) is new
        return data[:kept] + self.rng.bytes(len(data) - kept)

    def _flip(self, data: bytes) -> bytes | None:
        if not data:
            return None
        bit = int(self.rng.integers(len(data) * 8))
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        return bytes(flipped)

    def _replay(self) -> bytes | None:
        return self.captured[int(self.rng.integers(len(self.captured)))] if self.captured else None


class FaultProxy(BackgroundService):
    """Relays one driver's datagrams to `upstream` and the car's replies back, damaging both ways."""

    thread_name = "fault-proxy"

    def __init__(self, upstream: str, listen: str = "127.0.0.1:0", config: FaultConfig = FaultConfig(),
                 seed: int = 0):
        super().__init__()
        rng = np.random.default_rng(seed)
        self.counters: collections.Counter[str] = collections.Counter()
        self._to_car = _Direction("to_car", KIND_COMMAND_V2, config, rng, self.counters)
        self._to_driver = _Direction("to_driver", KIND_SENSORS_V2, config, rng, self.counters)
        self.upstream = parse_address(upstream)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.front.bind(parse_address(listen))
        except OSError as err:
            self.front.close()
            raise LinkError(f"cannot listen on {listen}: {err.strerror or err}") from None
        self.address: tuple[str, int] = self.front.getsockname()
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.connect(self.upstream)
        self._driver: tuple[str, int] | None = None

    def captured(self, direction: str) -> list[bytes]:
        """The latest CAPTURE_SIZE datagrams relayed `direction` ("to_car" or "to_driver"), oldest first."""
        if direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {DIRECTIONS}, got {direction!r}")
        return list((self._to_car if direction == "to_car" else self._to_driver).captured)

    def _send_car(self, data: bytes) -> None:
        try:
            self.back.send(data)
        except OSError:
            pass  # car not there (yet): like a radio link, the datagram is simply gone

    def _send_driver(self, data: bytes) -> None:
        if self._driver is not None:
            try:
                self.front.sendto(data, self._driver)
            except OSError:
                pass

    def serve(self) -> None:
        with selectors.DefaultSelector() as selector:
            selector.register(self.front, selectors.EVENT_READ)
            selector.register(self.back, selectors.EVENT_READ)
            while not self._stop.is_set():
                for key, _ in selector.select(timeout=self._to_car.config.hold_s / 4):
                    try:
                        if key.fileobj is self.front:
                            data, self._driver = self.front.recvfrom(65536)
                            self._to_car.relay(data, self._send_car)
                        else:
                            self._to_driver.relay(self.back.recv(65536), self._send_driver)
                    except OSError:
                        continue  # ICMP error from a peer that went away
                self._to_car.flush(self._send_car)
                self._to_driver.flush(self._send_driver)

    def _release(self) -> None:
        self.front.close()
        self.back.close()

"""A UDP proxy that damages traffic between a driver and a car: loss, reordering, duplicates, garbage.

    driver  <->  FaultProxy(listen)  <->  car(upstream)

The driver talks to the proxy's address as if it were the car; the proxy relays each datagram and, per
direction, drops it, sends it twice, holds it back until the next one has gone (reordering; a held
datagram that sees no successor is released after `hold_s`), or slips in a junk datagram (random bytes,
a good header with a bad checksum, or an oversized one). Seeded, so a failing test repeats.
"""

from __future__ import annotations

import collections
import dataclasses
import selectors
import socket
import time

import numpy as np

from stochact.link import BackgroundService, LinkError, parse_address
from stochact.link.protocol import COMMAND_SIZE, KIND_COMMAND, KIND_SENSORS, MAGIC, SENSORS_SIZE


@dataclasses.dataclass(frozen=True)
class FaultConfig:
    """Per-datagram fault probabilities, applied independently to each direction."""

    loss: float = 0.3
    duplicate: float = 0.1
    reorder: float = 0.2
    garbage: float = 0.1
    """Chance that a junk datagram is sent just before a relayed one."""
    hold_s: float = 0.05
    """Longest a reordered datagram waits for a successor (wall-clock seconds)."""

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "garbage"):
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

    def relay(self, data: bytes, send) -> None:
        c, rng = self.config, self.rng
        self.counters[f"{self.name}/in"] += 1
        if rng.random() < c.garbage:
            send(self._junk())
            self.counters[f"{self.name}/garbage"] += 1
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
        if choice == 1:  # right header and size, bad checksum: exercises the CRC, not the length check
            size = COMMAND_SIZE if self.kind == KIND_COMMAND else SENSORS_SIZE
            body = bytes([MAGIC, self.kind]) + rng.bytes(size - 3)
            return body + bytes([int(rng.integers(256))])
        return bytes([MAGIC, self.kind]) + rng.bytes(int(rng.integers(100, 1400)))  # oversized


class FaultProxy(BackgroundService):
    thread_name = "fault-proxy"

    """Relays one driver's datagrams to `upstream` and the car's replies back, damaging both ways."""

    def __init__(self, upstream: str, listen: str = "127.0.0.1:0", config: FaultConfig = FaultConfig(),
                 seed: int = 0):
        super().__init__()
        rng = np.random.default_rng(seed)
        self.counters: collections.Counter[str] = collections.Counter()
        self._to_car = _Direction("to_car", KIND_COMMAND, config, rng, self.counters)
        self._to_driver = _Direction("to_driver", KIND_SENSORS, config, rng, self.counters)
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

"""The car's UDP link: wire format, pairing key, the simulated car, the driver-side client, and the firmware.

The byte layout and threat model are in docs/car-protocol.md. Everything binds to loopback unless told
otherwise, and only a driver holding the car's pairing key can move it unless told `--insecure`.
"""

from __future__ import annotations

import math
import threading
from typing import Self


class LinkError(RuntimeError):
    """A link problem the user can fix (bad address, busy port, unreachable car); one line, no traceback."""


def parse_address(text: str) -> tuple[str, int]:
    """'HOST:PORT' -> (host, port). Port 0 lets the OS pick (servers only)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise LinkError(f"address must be HOST:PORT with PORT in 0..65535, got {text!r}")
    return host, int(port)


def format_address(address: tuple[str, int]) -> str:
    return f"{address[0]}:{address[1]}"


def check_positive(name: str, value: float) -> float:
    """`value` if it is a finite number > 0; else ValueError naming `name` (NaN and inf are refused:
    an infinite time scale or timeout would switch the watchdog or a wait off)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


class BackgroundService:
    """A loop (`serve`) that runs in a daemon thread between `start()` and `close()`; also a context manager.

    Subclasses poll `self._stop` in `serve` and free their sockets in `_release`.
    """

    thread_name = "stochact-link"

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def serve(self) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        """Close what the service holds, after its thread has stopped."""

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> Self:
        self._thread = threading.Thread(target=self.serve, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._release()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


__all__ = ["BackgroundService", "LinkError", "check_positive", "format_address", "parse_address"]

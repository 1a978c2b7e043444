"""The car's UDP link: wire format, the simulated car, the driver-side client, and the car's firmware.

The byte layout is in docs/car-protocol.md. Everything binds to loopback unless told otherwise.
"""

from __future__ import annotations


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


__all__ = ["LinkError", "format_address", "parse_address"]

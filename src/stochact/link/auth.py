"""The car's pairing key: made once by `stochact car-pair`, copied to the car by cable, never sent over the air.

Every authenticated datagram ends in a tag, HMAC-SHA256 (RFC 2104) truncated to TAG_SIZE bytes, keyed
with this key. The file holds the key as one line of hex, the same bytes on the computer and on the
car (`car.key` beside `wifi_config.py`); the firmware computes the same HMAC from `hashlib` alone,
since MicroPython has no `hmac` module. The key's value is never printed: `repr` hides it, and the
errors about a bad file name the file, never its content.
"""

from __future__ import annotations

import binascii
import hashlib
import hmac
import os
import secrets
from pathlib import Path

from stochact.link import LinkError

KEY_SIZE = 32
"""Bytes of key: SHA-256's output size, the length RFC 2104 recommends for HMAC-SHA256."""
TAG_SIZE = 16
"""Bytes of HMAC-SHA256 kept per datagram: a forger's chance per try is 2**-128."""
NONCE_SIZE = 8
"""Bytes of each side's session nonce; fresh from the OS's random source per handshake."""
DEFAULT_KEY_PATH = Path("~/.config/stochact/car.key")
"""Where `car-pair` writes the key and the driving commands look for it (`~` expanded)."""
BOARD_KEY_FILE = "car.key"
"""Its name on the car, beside `wifi_config.py`."""


class CarKey:
    """A pairing key. It signs (`tag`) and checks (`verify`) datagrams; its bytes stay inside."""

    def __init__(self, secret: bytes):
        if len(secret) != KEY_SIZE:
            raise ValueError(f"a car key is {KEY_SIZE} bytes, got {len(secret)}")
        self._secret = bytes(secret)

    def tag(self, message: bytes) -> bytes:
        return hmac.new(self._secret, message, hashlib.sha256).digest()[:TAG_SIZE]

    def verify(self, message: bytes, tag: bytes) -> bool:
        """Constant-time, so the time a wrong tag takes to refuse says nothing about the right one."""
        return hmac.compare_digest(self.tag(message), tag)

    @property
    def secret(self) -> bytes:
        """The raw key, for the key file and the firmware (which computes its own HMAC)."""
        return self._secret

    def __repr__(self) -> str:
        return "CarKey(<hidden>)"


def generate_key() -> CarKey:
    return CarKey(secrets.token_bytes(KEY_SIZE))


def new_nonce() -> bytes:
    return secrets.token_bytes(NONCE_SIZE)


def key_path(path: Path | None) -> Path:
    """The key file to use: `path`, or DEFAULT_KEY_PATH."""
    return (DEFAULT_KEY_PATH if path is None else path).expanduser()


def write_key(path: Path, key: CarKey, *, overwrite: bool = False) -> Path:
    """Write `key` to `path`, readable by its owner only (0600 from the start: no window where it is not)."""
    path = path.expanduser()
    if path.exists() and not overwrite:
        raise LinkError(
            f"{path} already holds a car key; a new one unpairs every car that has the old one "
            "(pass --force to replace it)"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0)
    fd = os.open(path, flags, 0o600)
    os.fchmod(fd, 0o600)  # an existing file keeps its old mode through O_CREAT
    with os.fdopen(fd, "w") as file:
        file.write(key.secret.hex() + "\n")
    return path


def load_key(path: Path) -> CarKey:
    """Read a key file; LinkError in one line naming the file and the fix if it is missing or damaged."""
    path = path.expanduser()
    fix = "run `stochact car-pair` and copy the key to the car (docs/car-protocol.md)"
    try:
        text = path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise LinkError(
            f"no car key at {path}: the car takes only authenticated commands; {fix}, "
            "or pass --insecure for a bench test with an unpaired car"
        ) from None
    except UnicodeDecodeError:
        raise LinkError(f"car key {path} is not a line of hex digits; {fix}") from None
    try:
        secret = binascii.unhexlify(text)
    except (binascii.Error, ValueError):
        raise LinkError(f"car key {path} is not a line of hex digits; {fix}") from None
    if len(secret) != KEY_SIZE:
        raise LinkError(f"car key {path} holds {len(secret)} bytes, a car key is {KEY_SIZE}; {fix}")
    return CarKey(secret)


__all__ = ["BOARD_KEY_FILE", "CarKey", "DEFAULT_KEY_PATH", "KEY_SIZE", "NONCE_SIZE", "TAG_SIZE",
           "generate_key", "key_path", "load_key", "new_nonce", "write_key"]

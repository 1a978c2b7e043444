"""Writing output files so that nothing is lost or redirected.

Every file stochact writes goes through here: it is written under a temporary name in the same folder, flushed,
then renamed over the target. A rename replaces a symbolic link at the target rather than writing through it, so a
link planted in an output folder cannot make stochact overwrite the file it points to, and a reader (or a kill)
never sees half a file: the target holds either its old content or the whole new one.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

_UMASK = os.umask(0o022)
os.umask(_UMASK)
"""The process's umask, read once: temporary files are created private, and get the usual mode before the rename."""


def temporary_beside(path: str | os.PathLike, suffix: str = "") -> Path:
    """A new, empty, private file in `path`'s folder, named after it and ending in `suffix` (so that writers which
    pick a format from the name still can), for `move_into_place` to put at `path` later."""
    target = Path(path)
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=f".tmp{suffix}", dir=target.parent)
    os.close(fd)
    return Path(name)


def move_into_place(temporary: Path, path: str | os.PathLike) -> None:
    """Give `temporary` the usual file mode and rename it onto `path`, replacing whatever is there (a planted link
    included, without following it)."""
    os.chmod(temporary, 0o666 & ~_UMASK)
    os.replace(temporary, path)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """A fresh temporary path beside `path` for a writer that wants a file name (h5py, safetensors, PyAV); it is
    renamed onto `path` when the block ends without an exception, and removed otherwise."""
    temporary = temporary_beside(path, suffix)
    try:
        yield temporary
        move_into_place(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w") -> Iterator[IO]:
    """`open(path, mode)` for writing ("w" or "wb"), made atomic: the content appears at `path` whole, on
    success only."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes a whole file: mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as temporary:
        with open(temporary, mode) as file:
            yield file
            file.flush()
            os.fsync(file.fileno())


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write `text` to `path` atomically (see the module docstring); returns the path."""
    with atomic_open(path, "w") as file:
        file.write(text)
    return Path(path)


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically (see the module docstring); returns the path."""
    with atomic_open(path, "wb") as file:
        file.write(data)
    return Path(path)


def save_figure(figure, path: str | os.PathLike, **savefig_options) -> Path:
    """`figure.savefig(path)` (matplotlib) made atomic, in the format that `path`'s suffix names."""
    path = Path(path)
    with atomic_path(path, path.suffix) as temporary:
        figure.savefig(temporary, format=path.suffix[1:], **savefig_options)
    return path

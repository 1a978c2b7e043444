"""The optional dependencies and the pyproject extra that installs each, so that a missing one is named in one line
with its fix wherever it is found missing (a command, an env id, a driver)."""

from __future__ import annotations

EXTRAS = {
    "pyarrow": "formats",
    "av": "formats",
    "imageio_ffmpeg": "formats",
    "tensorboard": "formats",
    "minari": "formats",
    "gymnasium_robotics": "robotics",
    "serial": "robots",
    "cv2": "robots",
}
"""Top-level module -> the extra (`pip install "stochact[EXTRA]"`) that installs it."""


def extra_for(error: ModuleNotFoundError) -> tuple[str, str] | None:
    """(missing top-level module, its extra) for an import error of an optional dependency; None for anything else."""
    top = (error.name or getattr(error.__cause__, "name", None) or "").partition(".")[0]
    return (top, EXTRAS[top]) if top in EXTRAS else None


def install_hint(extra: str) -> str:
    """The command that installs an extra, as a user would type it."""
    return f'pip install "stochact[{extra}]"'

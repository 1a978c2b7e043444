"""Real arms and cameras behind the interface the simulated arm also implements (`stochact.robots.driver`).

One driver per file: `dobot` (the Dobot Magician over USB serial), `mujoco_arm` (the simulated tasks' arm); an
overhead camera through OpenCV (`camera`); the calibration file that places the workspace in the picture
(`calibration`); the Gymnasium env that teleop and `drive_arm` run on (`env`, `stochact/DobotReal-v0`). Wiring,
permissions, calibration and safety are in docs/real-arm.md.

pyserial and OpenCV come with the `robots` extra; a driver that needs one that is missing says so in one line.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from stochact.extras import install_hint

EXTRA = "robots"


class RobotError(OSError):
    """An arm or camera that cannot be used or stopped answering; the message is one line naming the device, what
    happened and what to do. The arm has been stopped when this is raised by a driver."""


class WorkspaceError(RobotError):
    """A commanded position outside the workspace box; nothing was sent to the arm."""


class ArmAlarm(RobotError):
    """The arm reported an alarm (a joint limit, lost steps, an unreachable target); the arm has been stopped."""


def require(module: str, package: str) -> ModuleType:
    """Import an optional dependency of the `robots` extra, or raise a one-line RobotError saying how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise RobotError(f"{package} is not installed (module {module}): {install_hint(EXTRA)}") from None


__all__ = ["ArmAlarm", "RobotError", "WorkspaceError", "require"]

"""Teleoperation: record demonstrations from a game controller or the keyboard in a pygame window.

Mappings are documented in docs/teleop.md; the CLI is `stochact teleop` (stochact.link.cli).
"""

from __future__ import annotations

import os

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")  # keep pygame's banner out of CLI output


class InputError(RuntimeError):
    """An input device that cannot be used (unknown name, no controller plugged in)."""


class DisplayError(RuntimeError):
    """No window can be shown (no desktop, or SDL cannot open it); the message names the cause and the fix."""


__all__ = ["DisplayError", "InputError"]

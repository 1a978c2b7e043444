"""Windows on a desktop: the settings that let pygame and MuJoCo share one process, and the car-sim view.

SDL's default window framebuffer is an OpenGL texture drawn through GLX. Mesa keeps one current
context per thread across GLX and EGL, so once MuJoCo also renders (EGL or GLFW) the two clash: an X
error (BadAccess on X_GLXMakeCurrent) or a window that stays black. With
SDL_FRAMEBUFFER_ACCELERATION=0 SDL fills the window from memory instead -- a picture at 5 Hz costs
nothing -- and every MuJoCo backend works beside it.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pygame

from stochact.teleop import DisplayError

GL_BACKENDS = ("egl", "glfw", "osmesa")
"""MuJoCo GL backends tried, in order, on a desktop when MUJOCO_GL is not set: EGL (as headless runs),
GLFW (GLX on X11), OSMesa (software). The first that renders a frame is used."""

_PROBE = "import mujoco; mujoco.Renderer(mujoco.MjModel.from_xml_string('<mujoco/>'), 8, 8).render()"
PROBE_TIMEOUT_S = 20.0


DISPLAY_VARIABLES = ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER")
HEADLESS_DRIVERS = ("dummy", "offscreen")
"""SDL video drivers that show nothing: used when asked for by hand (tests), refused as a fallback."""
_NO_WINDOW_FIX = ("run it on a desktop (or over `ssh -X`), or set SDL_VIDEODRIVER=dummy to run it "
                  "without a window (scripted input, tests)")


def has_display() -> bool:
    """Whether a desktop is there to show a window (X11 or Wayland)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_display() -> str:
    """Initialise pygame's display and return SDL's video driver, or raise DisplayError in one line.

    Without a desktop SDL falls back to an invisible offscreen window, and a session would then wait
    silently for keys nobody can press; so that fallback is refused, and so is a failing init. A
    driver chosen by hand (SDL_VIDEODRIVER=dummy) is obeyed. Safe to call again.
    """
    chosen = os.environ.get("SDL_VIDEODRIVER")
    if not has_display() and not chosen:
        raise DisplayError(f"no display for the window: none of DISPLAY, WAYLAND_DISPLAY or SDL_VIDEODRIVER "
                           f"is set; {_NO_WINDOW_FIX}")
    settings = ", ".join(f"{name}={os.environ[name]}" for name in DISPLAY_VARIABLES if os.environ.get(name))
    try:
        pygame.display.init()
    except pygame.error as err:
        raise DisplayError(f"cannot open a window with {settings}: SDL says {str(err).strip()!r}; is the "
                           f"desktop running and reachable? Otherwise {_NO_WINDOW_FIX}") from None
    driver = pygame.display.get_driver()
    if not chosen and driver in HEADLESS_DRIVERS:
        pygame.display.quit()
        raise DisplayError(f"cannot open a window with {settings}: SDL reached no desktop there and fell back "
                           f"to {driver!r}, which shows nothing; is the desktop running and reachable? "
                           f"Otherwise {_NO_WINDOW_FIX}")
    return driver


def prepare_display() -> str | None:
    """Choose settings for a window beside MuJoCo rendering; call before MuJoCo is imported.

    Without a display nothing changes and None is returned: headless runs keep EGL. On a desktop SDL
    draws without OpenGL, and MUJOCO_GL, unless set by hand, becomes the first of `GL_BACKENDS` that
    renders here (MuJoCo reads it once, at import; after that the choice is MuJoCo's). Returns MUJOCO_GL.
    """
    if not has_display():
        return None
    os.environ.setdefault("SDL_FRAMEBUFFER_ACCELERATION", "0")
    if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules:
        working = next((backend for backend in GL_BACKENDS if renders(backend)), None)
        if working is not None:  # with none, MuJoCo's own error will name the problem at the first frame
            os.environ["MUJOCO_GL"] = working
    return os.environ.get("MUJOCO_GL")


def renders(backend: str) -> bool:
    """Whether MuJoCo renders a frame with `backend`, tried in a child process (the choice is per process)."""
    try:
        probe = subprocess.run([sys.executable, "-c", _PROBE], env={**os.environ, "MUJOCO_GL": backend},
                               capture_output=True, timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return False
    return probe.returncode == 0


class CarSimWindow:
    """A pygame window showing the simulated car; calling it draws a frame (False once closed)."""

    MAX_SIZE = (1200, 640)
    FPS = 20

    def __init__(self, task: str):
        self.task = task
        self.screen: pygame.Surface | None = None

    def __enter__(self) -> CarSimWindow:
        prepare_display()
        open_display()
        self.clock = pygame.time.Clock()
        return self

    def __call__(self, frame: np.ndarray) -> bool:
        if any(event.type == pygame.QUIT for event in pygame.event.get()):
            return False
        height, width = frame.shape[:2]
        scale = min(self.MAX_SIZE[0] / width, self.MAX_SIZE[1] / height)
        size = (int(width * scale), int(height * scale))
        if self.screen is None:
            self.screen = pygame.display.set_mode(size)
            pygame.display.set_caption(f"stochact car-sim: {self.task}")
        picture = pygame.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1)))  # wants (W, H, 3)
        self.screen.blit(pygame.transform.smoothscale(picture, size), (0, 0))
        pygame.display.flip()
        self.clock.tick(self.FPS)
        return True

    def __exit__(self, *exc_info) -> None:
        pygame.display.quit()

"""How teleop picks its window and MuJoCo GL settings: untouched without a display, probed on one."""

import os
import sys

import pytest

from stochact.teleop import window


@pytest.fixture
def environ(monkeypatch):
    """os.environ as a user's shell would leave it, restored after the test."""
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "SDL_FRAMEBUFFER_ACCELERATION"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.delitem(sys.modules, "mujoco", raising=False)  # as before the task loads MuJoCo
    return monkeypatch


def test_without_a_display_nothing_changes(environ):
    environ.setattr(window, "renders", lambda backend: pytest.fail("probed without a display"))
    before = dict(os.environ)
    assert window.prepare_display() is None
    assert dict(os.environ) == before


def test_on_a_desktop_the_first_backend_that_renders_is_chosen(environ):
    environ.setenv("WAYLAND_DISPLAY", "wayland-0")
    tried = []
    environ.setattr(window, "renders", lambda backend: tried.append(backend) or backend == "glfw")
    assert window.prepare_display() == "glfw"
    assert tried == ["egl", "glfw"]
    assert os.environ["MUJOCO_GL"] == "glfw" and os.environ["SDL_FRAMEBUFFER_ACCELERATION"] == "0"


def test_settings_made_by_hand_are_kept(environ):
    environ.setenv("DISPLAY", ":9")
    environ.setenv("MUJOCO_GL", "osmesa")
    environ.setenv("SDL_FRAMEBUFFER_ACCELERATION", "opengl")
    environ.setattr(window, "renders", lambda backend: pytest.fail("probed although MUJOCO_GL was set"))
    assert window.prepare_display() == "osmesa"
    assert os.environ["SDL_FRAMEBUFFER_ACCELERATION"] == "opengl"


def test_no_working_backend_leaves_mujoco_to_name_the_problem(environ):
    environ.setenv("DISPLAY", ":9")
    environ.setattr(window, "renders", lambda backend: False)
    assert window.prepare_display() is None and "MUJOCO_GL" not in os.environ


def test_the_probe_renders_with_a_real_backend_and_rejects_a_bad_one():
    assert window.renders("egl")  # headless EGL, as the rest of the suite renders
    assert not window.renders("no-such-backend")

"""How teleop picks its window and MuJoCo GL settings: untouched without a display, probed on one."""

import os
import sys

import pytest

from stochact.teleop import window
from stochact.teleop import DisplayError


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


@pytest.mark.parametrize("settings, message", [
    ({}, "none of DISPLAY, WAYLAND_DISPLAY or SDL_VIDEODRIVER is set"),
    ({"SDL_VIDEODRIVER": "x11"}, "SDL_VIDEODRIVER=x11: SDL says"),  # asked for X11, and there is none
    ({"DISPLAY": ":77"}, "DISPLAY=:77: SDL reached no desktop there and fell back"),  # no X server at :77
])
def test_no_window_is_one_line_naming_the_cause_and_the_fix(environ, settings, message):
    environ.delenv("SDL_VIDEODRIVER", raising=False)
    for name, value in settings.items():
        environ.setenv(name, value)
    with pytest.raises(DisplayError, match=message) as err:
        window.open_display()
    assert "SDL_VIDEODRIVER=dummy" in str(err.value) and "\n" not in str(err.value)
    assert not window.pygame.display.get_init()


def test_a_headless_driver_chosen_by_hand_is_obeyed(environ):
    environ.setenv("SDL_VIDEODRIVER", "dummy")
    try:
        assert window.open_display() == "dummy"
    finally:
        window.pygame.display.quit()


def test_cli_teleop_without_a_display_fails_at_once(environ, tmp_path):
    import typer
    from typer.testing import CliRunner

    from stochact.link.cli import register

    environ.delenv("SDL_VIDEODRIVER", raising=False)
    app = typer.Typer()
    register(app)
    out = tmp_path / "demos.hdf5"
    result = CliRunner().invoke(app, ["teleop", "stochact/DriveStraight-v0", "--out", str(out), "--input", "keyboard"])
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert result.output.strip().splitlines() == [result.output.strip()] and "no display" in result.output
    assert not out.exists()

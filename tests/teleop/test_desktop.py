"""Teleoperation as a person does it: the real command on a real X server (Xvfb), real key events (XTEST,
through xdotool), the saved episode checked against the keys, and the window's pixels against the scene.

Nothing is set by hand in the commands' environment (no MUJOCO_GL, no SDL_*): the commands choose.
The screen is read with Pillow's ImageGrab over XCB. Needs `apt-get install xvfb xdotool`; skipped
without them.
"""

import os


os.environ.setdefault("MUJOCO_GL", "egl")  # this process renders the expected pictures headless

import select
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from PIL import Image, ImageGrab, features

import stochact
from stochact.data.hdf5 import load_demonstrations
from stochact.link.auth import generate_key, write_key
from stochact.teleop.session import TeleopConfig

pytestmark = pytest.mark.desktop

SRC = Path(stochact.__file__).resolve().parents[1]
PICTURE_WITHIN_S = 60.0
"""How soon after the command starts its window must show the task. The target is 5 s (measured 2.7-3.3 s on an idle
2-core machine, mostly importing torch); the bound leaves room for a loaded CI machine (a CI run once took over 30 s),
so the test checks that the picture comes, not how fast."""
SETTLE_S = 0.5
"""Pause between key groups: at least two 5 Hz frames, so each group is its own run of actions."""


@pytest.fixture(scope="module")
def display():
    missing = [tool for tool in ("Xvfb", "xdotool") if shutil.which(tool) is None]
    if missing:
        pytest.skip(f"needs {' and '.join(missing)} on PATH (Debian: apt-get install xvfb xdotool)")
    if not features.check("xcb"):
        pytest.skip("this Pillow cannot read an X screen (built without XCB)")
    read, write = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
        pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    os.close(write)
    number, deadline = b"", time.monotonic() + 10.0
    while not number.endswith(b"\n") and select.select([read], [], [], max(0.0, deadline - time.monotonic()))[0]:
        chunk = os.read(read, 16)  # Xvfb writes the free display number it took, then a newline; it
        if not chunk:  # dies if the pipe closes before the newline
            break
        number += chunk
    os.close(read)
    number = number.decode().strip()
    try:
        if not number:
            pytest.fail("Xvfb did not report a display within 10 s")
        yield f":{number}"
    finally:
        server.terminate()
        try:
            server.wait(5)
        except subprocess.TimeoutExpired:
            server.kill()


def stochact_command(display: str, *args: str) -> subprocess.Popen:
    """The CLI as a user starts it on that desktop: only DISPLAY set, nothing for MuJoCo or SDL."""
    chosen_by_hand = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "SDL_VIDEODRIVER", "SDL_FRAMEBUFFER_ACCELERATION",
                      "WAYLAND_DISPLAY")
    env = {k: v for k, v in os.environ.items() if k not in chosen_by_hand}
    env.update(DISPLAY=display, PYTHONPATH=str(SRC), OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-c", "from stochact.cli import app; app()", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def xdotool(display: str, *args: str, timeout: float = 10.0) -> str:
    result = subprocess.run(["xdotool", *args], env={**os.environ, "DISPLAY": display}, capture_output=True,
                            text=True, timeout=timeout, check=True)
    return result.stdout.strip()


def find_window(display: str, title: str, process: subprocess.Popen, timeout: float = PICTURE_WITHIN_S) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(f"the command ended before its window opened:\n{process.stdout.read()}")
        # SDL names windows by _NET_WM_NAME only, which `search --name` misses; its _NET_WM_PID finds them.
        found = subprocess.run(["xdotool", "search", "--pid", str(process.pid)], capture_output=True, text=True,
                               env={**os.environ, "DISPLAY": display}, timeout=5)
        for window in found.stdout.split():
            if xdotool(display, "getwindowname", window).startswith(title):
                return window
        time.sleep(0.1)
    process.kill()
    pytest.fail(f"no window {title!r} within {timeout} s:\n{process.communicate()[0]}")


def window_pixels(display: str, window: str) -> np.ndarray:
    geometry = dict(line.split("=") for line in xdotool(display, "getwindowgeometry", "--shell", window).split())
    x, y, width, height = (int(geometry[k]) for k in ("X", "Y", "WIDTH", "HEIGHT"))
    return np.asarray(ImageGrab.grab(bbox=(x, y, x + width, y + height), xdisplay=display).convert("RGB"))


def expected_picture(task: str, seed: int = 0) -> np.ndarray:
    env = gymnasium.make(task, render_mode="rgb_array")
    env.reset(seed=seed)
    frame = env.render()
    env.close()
    return frame


def picture_difference(shown: np.ndarray, frame: np.ndarray, max_size: tuple[int, int]) -> float:
    """Mean absolute difference (0-255) between the window's picture and the task's frame, over the picture's
    upper half (the controls' help covers part of the lower one)."""
    height, width = frame.shape[:2]
    scale = min(max_size[0] / width, max_size[1] / height)
    picture = shown[: int(height * scale), : int(width * scale)]
    small = np.asarray(Image.fromarray(picture).resize((width, height), Image.BILINEAR), dtype=float)
    return float(np.abs(small - frame)[: height // 2].mean())


def wait_for_scene(display: str, window: str, frame: np.ndarray, max_size: tuple[int, int],
                   timeout: float) -> np.ndarray:
    """The window's pixels once they show `frame` (not a uniform colour, close to the task's own picture)."""
    deadline = time.monotonic() + timeout
    while True:
        shown = window_pixels(display, window)
        if shown.reshape(-1, 3).std(axis=0).max() > 10 and picture_difference(shown, frame, max_size) < 12:
            return shown
        if time.monotonic() > deadline:
            pytest.fail(f"the window does not show the task within {timeout} s "
                        f"(difference {picture_difference(shown, frame, max_size):.1f})")
        time.sleep(0.1)


def hold(display: str, *keys: str, seconds: float) -> None:
    xdotool(display, "keydown", *keys)
    time.sleep(seconds)
    xdotool(display, "keyup", *keys)  # in order: releasing Up first stops the car whatever else is held
    time.sleep(SETTLE_S)


def press(display: str, key: str) -> None:
    xdotool(display, "key", key)
    time.sleep(SETTLE_S)


def runs(actions: np.ndarray) -> tuple[list[list], list[int]]:
    """Consecutive equal actions collapsed: (the distinct actions in order, how many steps each lasted)."""
    values, lengths = [], []
    for action in np.round(actions.astype(float), 2).tolist():
        if values and action == values[-1]:
            lengths[-1] += 1
        else:
            values.append(action)
            lengths.append(1)
    return values, lengths


def steady_runs(actions: np.ndarray) -> tuple[list[list], list[int]]:
    """`runs`, without one-frame runs: a chord's keys reach the X server one after the other, and a 5 Hz frame can
    fall between them, recording the chord's first key alone (which may itself be an action a group meant). Every
    group between the first and the last lasts at least two frames (`SETTLE_S`, `HOLD_S`), so a one-frame run
    there is a transition; the first and last runs start and end with the recording, and may be one frame."""
    values, lengths = runs(actions)
    merged: list[tuple[list, int]] = []
    for index, (value, length) in enumerate(zip(values, lengths)):
        if length == 1 and 0 < index < len(values) - 1:
            continue
        if merged and merged[-1][0] == value:
            merged[-1] = (value, merged[-1][1] + length)
        else:
            merged.append((value, length))
    return [v for v, _ in merged], [n for _, n in merged]


def finish(process: subprocess.Popen, timeout: float = 20.0) -> str:
    try:
        output, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        output, _ = process.communicate()
        pytest.fail(f"the command did not end after its episode:\n{output}")
    assert process.returncode == 0, output
    return output


# Key groups and the runs of actions they must record, per task. Arm: Up in the picture is -x, Right +y;
# the gripper starts as the task leaves it (Reach, PushPen closed; PickPlace open). Car: Up drives both
# motors at the 0.5 throttle, Left slows the left one to 40 %.
ARM_KEYS = [("hold", ("Up",)), ("hold", ("Right",)), ("press", "space")]
CAR_KEYS = [("hold", ("Up",)), ("hold", ("Up", "Left"))]


def arm_runs(closed: int) -> list[list]:
    return [[1, 1, 1, closed], [0, 1, 1, closed], [1, 1, 1, closed], [1, 2, 1, closed], [1, 1, 1, closed],
            [1, 1, 1, 1 - closed]]


CAR_RUNS = [[0.0, 0.0], [0.5, 0.5], [0.0, 0.0], [0.2, 0.5], [0.0, 0.0]]
EPISODES = {  # task: (key groups, runs of actions, which runs are the held keys)
    "stochact/Reach-v0": (ARM_KEYS, arm_runs(closed=1), (1, 3)),
    "stochact/PickPlace-v0": (ARM_KEYS, arm_runs(closed=0), (1, 3)),
    "stochact/PushPen-v0": (ARM_KEYS, arm_runs(closed=1), (1, 3)),
    "stochact/DriveStraight-v0": (CAR_KEYS, CAR_RUNS, (1, 3)),
    "stochact/LineFollow-v0": (CAR_KEYS, CAR_RUNS, (1, 3)),
}
HOLD_S = 0.8
"""How long a key group is held: 4 steps at 5 Hz."""


@pytest.mark.parametrize("task", list(EPISODES))
def test_teleop_window_shows_the_task_and_records_the_keys(display, task, tmp_path):
    keys, expected, held = EPISODES[task]
    frame = expected_picture(task)
    out = tmp_path / "mine.hdf5"
    started = time.monotonic()
    process = stochact_command(display, "teleop", task, "--out", str(out), "--input", "keyboard", "--episodes", "1")
    try:
        window = find_window(display, "stochact teleop", process)
        wait_for_scene(display, window, frame, TeleopConfig().max_picture,
                       timeout=PICTURE_WITHIN_S - (time.monotonic() - started))
        xdotool(display, "windowfocus", window)
        press(display, "Return")  # start
        for kind, what in keys:
            if kind == "hold":
                hold(display, *what, seconds=HOLD_S)
            else:
                press(display, what)
        xdotool(display, "key", "Return")  # save: the session ends after one episode
        output = finish(process)
    finally:
        process.kill()
    assert f"1 episode(s) saved to {out}" in output
    demos, info = load_demonstrations(out)
    values, lengths = steady_runs(demos.actions)
    assert values == expected, (values, lengths)
    assert all(2 <= lengths[run] <= 6 for run in held), lengths
    assert info.episodes[0].source == "human"


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_car_sim_window_shows_the_car_driven_from_a_teleop_window(display, tmp_path):
    task, address = "stochact/DriveStraight-v0", f"127.0.0.1:{free_udp_port()}"
    key = str(write_key(tmp_path / "car.key", generate_key()))
    frame = expected_picture(task)
    sim = stochact_command(display, "car-sim", "--window", "--task", task, "--listen", address,
                           "--duration", "40", "--key", key)
    teleop = None
    try:
        sim_window = find_window(display, "stochact car-sim", sim)
        before = wait_for_scene(display, sim_window, frame, (1200, 640), timeout=10.0)
        out = tmp_path / "car.hdf5"
        teleop = stochact_command(display, "teleop", task, "--out", str(out), "--input", "keyboard",
                                  "--car", address, "--key", key, "--episodes", "1")
        window = find_window(display, "stochact teleop", teleop)
        xdotool(display, "windowfocus", window)
        time.sleep(1.0)  # the link view's first frames
        press(display, "Return")
        hold(display, "Up", seconds=1.5)
        xdotool(display, "key", "Return")
        assert "1 episode(s) saved" in finish(teleop)
        after = window_pixels(display, sim_window)
    finally:
        for process in (teleop, sim):
            if process is not None:
                process.kill()
    demos, _ = load_demonstrations(out)
    values, lengths = runs(demos.actions)
    assert [0.5, 0.5] in values and lengths[values.index([0.5, 0.5])] >= 4, (values, lengths)
    moved = np.abs(after.astype(int) - before.astype(int)).max(axis=-1) > 60
    assert moved.sum() > 200  # the car drove across the sim's picture

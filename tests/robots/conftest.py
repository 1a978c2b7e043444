"""The simulated Dobot on a pty and a camera fed from a recorded video."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("serial")
cv2 = pytest.importorskip("cv2")

from tests.robots.dobot_sim import SimulatedDobot  # noqa: E402

ENV_ID = "stochact/DobotReal-v0"

FAST = {"time_scale": 4.0, "settle_s": 20.0}
"""Driver options for the simulator: the control clock 4x real time, and a generous wait for each step's move, so
a loaded machine makes a test slower, never wrong."""

VIDEO_SIZE = (96, 128)  # (height, width) px


@pytest.fixture
def sim():
    arm = SimulatedDobot()
    yield arm
    arm.close()


@pytest.fixture(scope="session")
def video(tmp_path_factory) -> Path:
    """An MJPG AVI whose frame i is filled with grey level 10 * i, with a white square at a known spot."""
    path = tmp_path_factory.mktemp("camera") / "overhead.avi"
    height, width = VIDEO_SIZE
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (width, height))
    assert writer.isOpened()
    for i in range(10):
        frame = np.full((height, width, 3), 10 * i, np.uint8)
        frame[20:40, 60:80] = 255
        writer.write(frame)
    writer.release()
    return path

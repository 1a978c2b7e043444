"""The overhead camera: frames from OpenCV (a device index, a video file or a stream URL), cropped and resized.

A live camera is read by a background thread that keeps only the newest frame: OpenCV's capture buffers several
frames, and a 5 Hz loop reading from that buffer would see the arm where it was half a second ago. A video file
(a recording standing in for the camera, as in the tests) is read frame by frame, one per `read()`, and starts
again from its first frame when it ends.
"""

from __future__ import annotations

import abc
import dataclasses
import threading
import time
from pathlib import Path

import numpy as np

from stochact.robots import RobotError, require


class Camera(abc.ABC):
    """A source of RGB frames, (H, W, 3) uint8."""

    name: str = "camera"

    @abc.abstractmethod
    def read(self) -> np.ndarray:
        """The newest frame; RobotError if the camera gives none."""

    def close(self) -> None:
        """Release the device."""


@dataclasses.dataclass(frozen=True)
class Crop:
    """The part of the camera picture that shows the workspace (px), cut out before the frame is resized."""

    x: int
    """Left edge (px from the picture's left)."""
    y: int
    """Top edge (px from the picture's top)."""
    width: int
    height: int

    def __post_init__(self) -> None:
        values = (self.x, self.y, self.width, self.height)
        if not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in values):
            raise ValueError(f"crop must be 4 integers (x, y, width, height px), got {values}")
        if self.x < 0 or self.y < 0 or self.width < 8 or self.height < 8:
            raise ValueError(f"crop {values} must start at x, y >= 0 and be at least 8 x 8 px")

    @classmethod
    def centre_square(cls, frame_shape: tuple[int, ...]) -> Crop:
        """The largest centred square: the crop used before the workspace has been calibrated."""
        height, width = frame_shape[:2]
        side = min(height, width)
        return cls((width - side) // 2, (height - side) // 2, side, side)

    def apply(self, frame: np.ndarray) -> np.ndarray:
        height, width = frame.shape[:2]
        if self.x + self.width > width or self.y + self.height > height:
            raise RobotError(f"crop ({self.x}, {self.y}, {self.width}, {self.height}) px does not fit the camera's "
                             f"{width} x {height} picture; calibrate again with `stochact arm-calibrate`")
        return frame[self.y : self.y + self.height, self.x : self.x + self.width]


def resize(frame: np.ndarray, side: int) -> np.ndarray:
    """`frame` resized to side x side px (area averaging when shrinking, as a camera's own binning does)."""
    cv2 = require("cv2", "opencv-python-headless")
    if frame.shape[:2] == (side, side):
        return np.ascontiguousarray(frame)
    shrinking = side < min(frame.shape[:2])
    return cv2.resize(frame, (side, side), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)


def parse_source(source: str | int) -> int | str:
    """A device index ("0" -> 0) or the file path / stream URL as given."""
    if isinstance(source, (int, np.integer)) and not isinstance(source, bool):
        return int(source)
    if not isinstance(source, str) or not source:
        raise ValueError(f"camera must be a device index (0), a video file or a stream URL, got {source!r}")
    return int(source) if source.isdigit() else source


class OpenCVCamera(Camera):
    """A camera OpenCV can open: `source` a device index ("0"), a video file, or a stream URL (rtsp://, http://)."""

    def __init__(self, source: str | int, first_frame_timeout_s: float = 5.0):
        cv2 = require("cv2", "opencv-python-headless")
        self._cv2 = cv2
        self.source = parse_source(source)
        self.name = f"camera {self.source!r}"
        self.is_file = isinstance(self.source, str) and "://" not in self.source
        if self.is_file and not Path(self.source).is_file():
            raise RobotError(f"{self.name}: no such video file (give a device index such as 0, a file or a URL)")
        self._capture = cv2.VideoCapture(self.source)
        if not self._capture.isOpened():
            hint = "is it plugged in? `ls /dev/video*` lists the devices" if isinstance(self.source, int) else \
                "is it a video OpenCV can decode / a reachable stream?"
            raise RobotError(f"{self.name} could not be opened: {hint}")
        self._latest: np.ndarray | None = None
        self._frame_ready = threading.Condition()
        self._closed = False
        self._thread: threading.Thread | None = None
        if not self.is_file:
            self._capture.set(cv2.CAP_PROP_BUFFERSIZE, 1)
            self._thread = threading.Thread(target=self._grab_forever, name="camera", daemon=True)
            self._thread.start()
        try:
            self._first = self._wait_for_frame(first_frame_timeout_s)
        except RobotError:
            self.close()
            raise

    def _rgb(self, frame: np.ndarray) -> np.ndarray:
        return self._cv2.cvtColor(frame, self._cv2.COLOR_BGR2RGB)

    def _grab_forever(self) -> None:
        while not self._closed:
            ok, frame = self._capture.read()
            if not ok:
                time.sleep(0.01)
                continue
            with self._frame_ready:
                self._latest = self._rgb(frame)
                self._frame_ready.notify_all()

    def _wait_for_frame(self, timeout: float) -> np.ndarray:
        if self.is_file:
            ok, frame = self._capture.read()
            if not ok:  # at the end of the recording: start it again
                self._capture.set(self._cv2.CAP_PROP_POS_FRAMES, 0)
                ok, frame = self._capture.read()
            if not ok:
                raise RobotError(f"{self.name} returns no frames (an empty or damaged video?)")
            return self._rgb(frame)
        with self._frame_ready:
            if not self._frame_ready.wait_for(lambda: self._latest is not None, timeout):
                raise RobotError(f"{self.name} opened but returned no frame within {timeout:.0f} s; is another "
                                 "program using it?")
            frame, self._latest = self._latest, None
            return frame

    def read(self) -> np.ndarray:
        if self._first is not None:  # the frame that proved the camera works
            frame, self._first = self._first, None
            return frame
        return self._wait_for_frame(1.0)

    def close(self) -> None:
        self._closed = True
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._capture.release()

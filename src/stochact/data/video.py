"""MP4 camera streams in and out through PyAV (FFmpeg's libraries), the way LeRobot stores images.

Frames are (T, H, W, 3) uint8 RGB. One file holds many episodes back to back; an episode is found by its
timestamps, so decoding works on presentation times, never on frame counts.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Iterable

import numpy as np

from stochact.data.checks import Budget, check_image_size


@dataclass(frozen=True)
class VideoConfig:
    """How frames are encoded: H.264, which every decoder reads (LeRobot's loader accepts h264, hevc and
    libsvtav1), with LeRobot's keyframe spacing. Full-resolution colour (yuv444p) rather than LeRobot's
    yuv420p: halving the colour resolution alone caps a rendered arm scene at about 36 dB PSNR, while
    yuv444p keeps it near 50 dB at crf 15 (49 dB at crf 18; tiny 32x48 test pictures need crf 15 for 40)."""

    codec: str = "h264"
    pix_fmt: str = "yuv444p"
    crf: int = 15
    """Constant rate factor: 0 is lossless, 23 FFmpeg's default; lower is larger and closer to the input."""
    gop: int = 2
    """Frames between keyframes; LeRobot uses 2 so that any frame decodes after at most one other."""
    preset: str = "veryfast"

    def __post_init__(self):
        if not 0 <= self.crf <= 51 or self.gop < 1:
            raise ValueError(f"VideoConfig needs 0 <= crf <= 51 and gop >= 1, got crf={self.crf}, gop={self.gop}")


class Mp4Writer:
    """Appends (H, W, 3) uint8 frames to one MP4 at a fixed rate; frame i is shown at time i / fps."""

    def __init__(self, path: str | os.PathLike, fps: int, height: int, width: int, config: VideoConfig = VideoConfig()):
        import av

        if fps < 1:
            raise ValueError(f"fps must be a positive integer, got {fps}")
        if "420" in config.pix_fmt and (height % 2 or width % 2):
            raise ValueError(f"{config.pix_fmt} video needs an even frame size, got {height}x{width}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.shape = (height, width, 3)
        self.frames = 0
        self._container = av.open(str(self.path), "w")
        options = {"crf": str(config.crf), "g": str(config.gop), "preset": config.preset}
        self._stream = self._container.add_stream(config.codec, rate=fps, options=options)
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, config.pix_fmt
        self._stream.time_base = Fraction(1, fps)

    def write(self, frames: Iterable[np.ndarray]) -> None:
        import av

        for frame in frames:
            frame = np.asarray(frame)
            if frame.shape != self.shape or frame.dtype != np.uint8:
                raise ValueError(f"frames must be {self.shape} uint8 RGB, got {frame.shape} {frame.dtype}")
            video_frame = av.VideoFrame.from_ndarray(frame, format="rgb24")
            video_frame.pts = self.frames
            self._container.mux(self._stream.encode(video_frame))
            self.frames += 1

    def close(self) -> None:
        if self._container is not None:
            self._container.mux(self._stream.encode())  # flush the encoder's delayed frames
            self._container.close()
            self._container = None

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def decode_mp4(
    path: str | os.PathLike, max_side: int | None = None, budget: Budget | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Every frame of the first video stream, (N, H, W, 3) uint8, and its presentation time in seconds, (N,).

    With `max_side`, frames are shrunk (area averaging, aspect kept, even sizes) so that the longer side is at
    most that many pixels: decoding straight to a small size keeps long 640x480 streams in memory. The stream's
    frame size is checked before decoding, and each decoded frame (twice: once stacked) is charged to `budget`.
    """
    import av

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"video {path} does not exist")
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as err:
        raise ValueError(f"{path} is not a readable video: {err}") from None
    with container:
        if not container.streams.video:
            raise ValueError(f"{path} holds no video stream")
        stream = container.streams.video[0]
        check_image_size(path, "video stream", stream.height, stream.width)
        stream.thread_type = "AUTO"
        size = _shrunk_size(stream.height, stream.width, max_side)
        frames, times = [], []
        try:
            for frame in container.decode(stream):
                if budget is not None:
                    budget.take(path, f"frame {len(frames)}", 2 * size[0] * size[1] * 3)
                frames.append(frame.to_ndarray(format="rgb24", height=size[0], width=size[1], interpolation="AREA"))
                times.append(float(frame.pts * stream.time_base))
        except (av.error.FFmpegError, TypeError) as err:  # a damaged packet, or a frame without a timestamp
            raise ValueError(f"{path} is damaged: {err}") from None
    if not frames:
        raise ValueError(f"{path} holds no frames")
    order = np.argsort(times, kind="stable")
    return np.stack(frames)[order], np.asarray(times)[order]


def frames_at(frames: np.ndarray, times: np.ndarray, wanted: np.ndarray, tolerance: float, source: Path) -> np.ndarray:
    """The decoded frames shown at the `wanted` times (seconds); ValueError when one has no frame within tolerance."""
    index = np.clip(np.searchsorted(times, wanted), 1, len(times) - 1)
    nearer_left = np.abs(times[index - 1] - wanted) <= np.abs(times[index] - wanted)
    index = np.where(nearer_left, index - 1, index) if len(times) > 1 else np.zeros_like(index)
    error = np.abs(times[index] - wanted)
    if (error > tolerance).any():
        worst = int(np.argmax(error))
        raise ValueError(
            f"{source} has no frame at {wanted[worst]:.4f} s (nearest {times[index[worst]]:.4f} s); "
            "the video is shorter than its episodes' timestamps"
        )
    return frames[index]


def _shrunk_size(height: int, width: int, max_side: int | None) -> tuple[int, int]:
    if max_side is None or max(height, width) <= max_side:
        return height, width
    if max_side < 2:
        raise ValueError(f"max_side must be at least 2 pixels, got {max_side}")
    scale = max_side / max(height, width)
    return max(2, round(height * scale) // 2 * 2), max(2, round(width * scale) // 2 * 2)


def psnr(reference: np.ndarray, decoded: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB of uint8 images (inf when identical)."""
    mse = np.mean((reference.astype(np.float64) - decoded.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else float(10 * np.log10(255.0**2 / mse))

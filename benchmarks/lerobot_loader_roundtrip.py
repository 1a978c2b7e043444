"""Export -> LeRobot's own loader -> the same actions and frames. Prints one JSON line.

Run with a Python that has the standalone loader (`pip install lerobot-dataset==0.4.4`, module `ledataset`,
LeRobot's v3.0 LeRobotDataset) and stochact on the path:

    MUJOCO_GL=egl PYTHONPATH=src python benchmarks/lerobot_loader_roundtrip.py [--episodes 4]

LeRobot decodes video with torchcodec or torchvision, and neither has a wheel that loads with a CPU-only torch
2.13; torchvision is therefore stubbed (imported, never used on this path) and LeRobot's decode_video_frames
is replaced by a PyAV decode of the timestamps LeRobot asks for. Everything else is LeRobot's: info.json,
the episodes and tasks tables, the parquet data through Hugging Face datasets, the from_timestamp shift.
"""

from __future__ import annotations

import argparse
import importlib.machinery
import json
import sys
import tempfile
import types
from pathlib import Path

for name in ("torchvision", "torchvision.transforms"):
    stub = types.ModuleType(name)
    stub.__spec__ = importlib.machinery.ModuleSpec(name, None)
    sys.modules[name] = stub
sys.modules["torchvision"].transforms = sys.modules["torchvision.transforms"]

import av  # noqa: E402
import ledataset.datasets.lerobot_dataset as lerobot_dataset  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from stochact.data.collect import collect  # noqa: E402
from stochact.data.hdf5 import load_demonstrations  # noqa: E402
from stochact.data.lerobot import export_lerobot  # noqa: E402
from stochact.data.video import psnr  # noqa: E402


def pyav_decode_video_frames(video_path, timestamps, tolerance_s, backend=None) -> torch.Tensor:
    """LeRobot's contract: (N, C, H, W) float32 in [0, 1], the frames shown at `timestamps` (within tolerance)."""
    with av.open(str(video_path)) as container:
        stream = container.streams.video[0]
        decoded = [(float(f.pts * stream.time_base), f.to_ndarray(format="rgb24")) for f in container.decode(stream)]
    times = np.array([t for t, _ in decoded])
    frames = []
    for t in timestamps:
        nearest = int(np.argmin(np.abs(times - t)))
        if abs(times[nearest] - t) > tolerance_s:
            raise ValueError(f"no frame at {t} s in {video_path} (nearest {times[nearest]} s)")
        frames.append(torch.from_numpy(decoded[nearest][1]).permute(2, 0, 1).float() / 255)
    return torch.stack(frames)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=4)
    args = parser.parse_args()
    lerobot_dataset.decode_video_frames = pyav_decode_video_frames
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / "pushpen.hdf5"
        collect("stochact/PushPen-v0", args.episodes, 0, source, env_kwargs={"obs_mode": "image"}, progress=False)
        demos, info = load_demonstrations(source)
        root = export_lerobot(demos, info, Path(tmp) / "lerobot", fps=5, task="push the pen")
        dataset = lerobot_dataset.LeRobotDataset("local/pushpen", root=root)
        items = [dataset[i] for i in range(len(dataset))]
        actions = np.stack([item["action"].numpy() for item in items])
        frames = np.stack([(item["observation.images.image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for item in items])
        print(json.dumps({
            "bench": "lerobot_loader_roundtrip",
            "loader": "ledataset (lerobot-dataset) LeRobotDataset, PyAV frame decode",
            "episodes": dataset.num_episodes,
            "frames": dataset.num_frames,
            "actions_bit_exact": bool(actions.dtype == demos.actions.dtype and np.array_equal(actions, demos.actions)),
            "ee_pos_exact": bool(np.array_equal(np.stack([i["observation.ee_pos"].numpy() for i in items]), demos.observations["ee_pos"])),
            "tasks": sorted({item["task"] for item in items}),
            "psnr_db": round(psnr(demos.observations["image"], frames), 2),
            "worst_frame_psnr_db": round(min(psnr(a, b) for a, b in zip(demos.observations["image"], frames)), 2),
        }))


if __name__ == "__main__":
    main()

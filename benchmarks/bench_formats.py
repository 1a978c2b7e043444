"""`stochact analyze` on a LeRobot v3.0 folder of 200 episodes with 640x480 video, and the export round trip.

Writes the folder with stochact's exporter (pyarrow + PyAV H.264), then times the `analyze` command on it
end to end (decode, analysis, report). Prints JSON lines:

    python benchmarks/bench_formats.py [--episodes 200] [--steps 10] [--out /tmp/bench-formats]

The round trip (export -> load at full resolution -> same actions, PSNR of the frames) runs on the first
`--round-trip-episodes` episodes, so that the benchmark holds at most one full-resolution copy of the video.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
from gymnasium import spaces
from typer.testing import CliRunner

from stochact.cli import app
from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import DatasetInfo, EpisodeInfo
from stochact.data.lerobot import export_lerobot, load_lerobot
from stochact.data.video import psnr

HEIGHT, WIDTH = 480, 640


def synthetic_demos(episodes: int, steps: int, seed: int = 0) -> tuple[Demonstrations, DatasetInfo]:
    """A pick-left-or-right task: the camera shows a blob moving towards one of two goals, chosen per episode
    at random, and the two action dimensions (direction, gripper) move together: a joint-model dataset."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32)
    background = np.stack([x / WIDTH * 120, y / HEIGHT * 120, np.full_like(x, 60)], axis=-1)
    n = episodes * steps
    frames = np.empty((n, HEIGHT, WIDTH, 3), np.uint8)
    state = np.empty((n, 2), np.float32)
    actions = np.empty((n, 2), np.int64)
    for e in range(episodes):
        side = rng.integers(2)
        for t in range(steps):
            i = e * steps + t
            progress = t / max(steps - 1, 1)
            cx = WIDTH / 2 + (1 if side else -1) * progress * WIDTH / 3
            cy = HEIGHT / 2 + 40 * np.sin(3 * progress)
            blob = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / 800.0)[..., None]
            frames[i] = (background * (1 - blob) + np.array([230, 200, 40]) * blob).astype(np.uint8)
            state[i] = (cx / WIDTH, cy / HEIGHT)
            actions[i] = (side, side) if t == 0 else (side, int(progress > 0.5))
    obs_space = spaces.Dict({"top": spaces.Box(0, 255, (HEIGHT, WIDTH, 3), np.uint8), "pos": spaces.Box(0, 1, (2,), np.float32)})
    info = DatasetInfo(
        path=None, env_name=None, env_kwargs={}, env_type=None, observation_space=obs_space,
        action_space=spaces.MultiDiscrete([2, 2]), spaces_from="data",
        episodes=tuple(EpisodeInfo(f"demo_{e}", e * steps, steps, None, None, None, None) for e in range(episodes)),
    )
    return Demonstrations({"top": frames, "pos": state}, actions), info


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--round-trip-episodes", type=int, default=20)
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench-formats"))
    args = parser.parse_args()
    shutil.rmtree(args.out, ignore_errors=True)
    demos, info = synthetic_demos(args.episodes, args.steps)
    start = time.perf_counter()
    root = export_lerobot(demos, info, args.out / "lerobot", fps=10)
    export_s = time.perf_counter() - start
    size_mb = sum(f.stat().st_size for f in root.rglob("*") if f.is_file()) / 2**20
    print(json.dumps({"bench": "export_lerobot", "episodes": args.episodes, "frames": len(demos),
                      "resolution": f"{WIDTH}x{HEIGHT}", "seconds": round(export_s, 2), "folder_mb": round(size_mb, 1)}))

    start = time.perf_counter()
    result = CliRunner().invoke(app, ["analyze", str(root), "--out", str(args.out / "analysis")], catch_exceptions=False)
    analyze_s = time.perf_counter() - start
    assert result.exit_code == 0, result.output
    print(json.dumps({"bench": "analyze_lerobot", "episodes": args.episodes, "frames": len(demos),
                      "resolution": f"{WIDTH}x{HEIGHT}", "seconds": round(analyze_s, 2),
                      "verdict": result.stdout.splitlines()[:2]}))

    demos, info = synthetic_demos(args.round_trip_episodes, args.steps)
    root = export_lerobot(demos, info, args.out / "round-trip", fps=10)
    start = time.perf_counter()
    back, _ = load_lerobot(root)  # full resolution
    load_s = time.perf_counter() - start
    print(json.dumps({"bench": "round_trip", "episodes": args.round_trip_episodes, "load_full_res_seconds": round(load_s, 2),
                      "actions_bit_exact": bool(back.actions.dtype == demos.actions.dtype and np.array_equal(back.actions, demos.actions)),
                      "psnr_db": round(psnr(demos.observations["top"], back.observations["top"]), 2),
                      "worst_frame_psnr_db": round(min(psnr(a, b) for a, b in zip(demos.observations["top"], back.observations["top"])), 2)}))


if __name__ == "__main__":
    main()

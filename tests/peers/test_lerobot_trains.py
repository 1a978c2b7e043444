"""LeRobot's own `LeRobotDataset` reads a folder `stochact export` wrote, its statistics are the ones LeRobot
computes, and `lerobot-train` trains each of its policy families on it for a few steps, offline.

Runs in the venv with LeRobot 0.4.4 (`make lerobot-env`, docs/peers.md); skipped elsewhere.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pytestmark = pytest.mark.lerobot
lerobot_dataset = pytest.importorskip(
    "lerobot.datasets.lerobot_dataset", reason="LeRobot is not installed (it needs its own venv: docs/peers.md)"
)
compute_stats = pytest.importorskip("lerobot.datasets.compute_stats")

from stochact.cli import app  # noqa: E402
from stochact.data.hdf5 import load_demonstrations  # noqa: E402
from stochact.data.video import psnr  # noqa: E402

REACH_STATE = {"obs_mode": "state"}
REACH_IMAGE = {"obs_mode": "image", "image_size": 32}
LEROBOT_TRAIN = Path(sys.executable).with_name("lerobot-train")
SMALL_POLICIES = {
    # LeRobot's defaults, shrunk so that two steps take seconds on one CPU thread; no pretrained weights
    # (they would be downloaded).
    "act": ["--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64", "--policy.n_encoder_layers=1",
            "--policy.n_decoder_layers=1", "--policy.latent_dim=8", "--policy.chunk_size=5", "--policy.n_action_steps=5",
            "--policy.pretrained_backbone_weights=null"],
    "diffusion": ["--policy.down_dims=[16,32]", "--policy.horizon=8", "--policy.n_action_steps=4",
                  "--policy.drop_n_last_frames=3", "--policy.num_train_timesteps=10"],
    "vqbet": ["--policy.crop_shape=[28,28]", "--policy.vqvae_embedding_dim=32", "--policy.gpt_n_layer=1",
              "--policy.gpt_n_head=2", "--policy.gpt_hidden_dim=32", "--policy.gpt_input_dim=32",
              "--policy.gpt_output_dim=32", "--policy.vqvae_enc_hidden_dim=32", "--policy.spatial_softmax_num_keypoints=8"],
}
"""VQ-BeT takes exactly one camera (LeRobot's rule), so it trains on Reach from pixels; the others from state."""


def _export(tmp_path: Path, env_kwargs: dict, episodes: int = 3) -> tuple[Path, Path]:
    source = tmp_path / f"reach-{env_kwargs['obs_mode']}.hdf5"
    root = tmp_path / f"reach-{env_kwargs['obs_mode']}-lerobot"
    runner = CliRunner()
    for command in (
        ["collect", "stochact/Reach-v0", "--episodes", str(episodes), "--out", str(source), "--env-kwargs",
         json.dumps(env_kwargs), "--no-progress"],
        ["export", str(source), "--format", "lerobot", "--out", str(root), "--task", "reach the target"],
    ):
        result = runner.invoke(app, command)
        assert result.exit_code == 0, result.output
    return source, root


@pytest.fixture(scope="module")
def state_export(tmp_path_factory) -> tuple[Path, Path]:
    return _export(tmp_path_factory.mktemp("state"), REACH_STATE)


@pytest.fixture(scope="module")
def image_export(tmp_path_factory) -> tuple[Path, Path]:
    return _export(tmp_path_factory.mktemp("image"), REACH_IMAGE)


def test_lerobot_dataset_reads_the_export_frame_by_frame(image_export):
    source, root = image_export
    demos, _ = load_demonstrations(source)
    dataset = lerobot_dataset.LeRobotDataset("local/reach", root=root, video_backend="pyav")
    assert (dataset.num_episodes, dataset.num_frames) == (3, len(demos))
    items = [dataset[i] for i in range(len(dataset))]
    np.testing.assert_array_equal(np.stack([item["action"].numpy() for item in items]), demos.actions)
    state = np.concatenate([demos.observations["ee_pos"], demos.observations["gripper"]], axis=1)
    np.testing.assert_array_equal(np.stack([item["observation.state"].numpy() for item in items]), state)
    frames = np.stack([(item["observation.images.image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for item in items])
    assert psnr(demos.observations["image"], frames) >= 35
    assert {item["task"] for item in items} == {"reach the target"}
    assert dataset.meta.names["observation.state"] == ["ee_pos.0", "ee_pos.1", "ee_pos.2", "gripper"]


def test_the_stats_are_the_ones_lerobot_computes(image_export):
    """LeRobot's own compute_episode_stats and aggregate_stats on the same episodes, against meta/stats.json.
    LeRobot estimates quantiles from a 5000-bin histogram, so they agree to a bin."""
    source, root = image_export
    demos, info = load_demonstrations(source)
    state = np.concatenate([demos.observations["ee_pos"], demos.observations["gripper"]], axis=1)
    ours = {name: {key: np.asarray(value) for key, value in stats.items()}
            for name, stats in json.loads((root / "meta/stats.json").read_text()).items()}
    per_episode = []
    for episode in info.episodes:
        part = slice(episode.start, episode.start + episode.length)
        frames = demos.observations["image"][part]
        sampled = frames[compute_stats.sample_indices(len(frames))].transpose(0, 3, 1, 2).astype(np.float64)  # (N, 3, H, W)
        image = compute_stats.get_feature_stats(sampled, axis=(0, 2, 3), keepdims=True)
        per_episode.append({
            "action": compute_stats.get_feature_stats(demos.actions[part].astype(np.float32), axis=0, keepdims=False),
            "observation.state": compute_stats.get_feature_stats(state[part], axis=0, keepdims=False),
            "observation.images.image": {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in image.items()},
        })
    theirs = compute_stats.aggregate_stats(per_episode)
    for name, stats in theirs.items():
        assert set(stats) <= set(ours[name]), name
        span = np.maximum(stats["max"] - stats["min"], 1e-6)
        for key, value in stats.items():
            tolerance = 2 * span / 5000 + 1e-6 if key.startswith("q") else 1e-5
            difference = np.abs(ours[name][key] - value)
            assert (difference <= tolerance).all(), f"{name} {key}: ours {ours[name][key]}, LeRobot's {value}"


@pytest.mark.parametrize("policy", sorted(SMALL_POLICIES))
def test_lerobot_train_runs_on_the_export(state_export, image_export, tmp_path, policy):
    _, root = image_export if policy == "vqbet" else state_export
    command = [
        str(LEROBOT_TRAIN), f"--policy.type={policy}", *SMALL_POLICIES[policy], "--policy.device=cpu",
        "--policy.push_to_hub=false", f"--dataset.repo_id=local/{root.name}", f"--dataset.root={root}",
        "--dataset.video_backend=pyav", "--steps=2", "--batch_size=4", "--num_workers=0", "--log_freq=1",
        "--save_freq=2", "--eval_freq=0", "--wandb.enable=false", f"--output_dir={tmp_path / 'run'}",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_LEROBOT_HOME": str(tmp_path / "hub"), "OMP_NUM_THREADS": "1"}
    result = subprocess.run(command, env=env, capture_output=True, text=True)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-4000:]
    losses = [float(loss) for loss in re.findall(r"step:\d+ .*?loss:(\S+)", output)]
    assert len(losses) == 2 and np.isfinite(losses).all(), output[-4000:]
    model = tmp_path / "run/checkpoints/last/pretrained_model"
    assert (model / "model.safetensors").is_file()
    assert json.loads((model / "config.json").read_text())["type"] == policy

"""Minari datasets written by Minari's own storage (HDF5 layout, JPEG images), read without its env."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from gymnasium import spaces

from stochact.data.formats import dataset_format, load_dataset

minari_storage = pytest.importorskip("minari.dataset.minari_storage")
from minari.data_collector import EpisodeBuffer  # noqa: E402

OBS = spaces.Dict({"camera": spaces.Box(0, 255, (32, 32, 3), np.uint8), "pos": spaces.Box(-1, 1, (2,), np.float32)})
ACTIONS = spaces.MultiDiscrete([3, 2])


def _write(root, lengths=(4, 6)):
    """A dataset folder as `minari.create_dataset_from_buffers` leaves it: <root>/data/{metadata.json,main_data.hdf5}."""
    root.mkdir()
    storage = minari_storage.MinariStorage.new(root / "data", observation_space=OBS, action_space=ACTIONS)
    rng = np.random.default_rng(0)
    truth = []
    buffers = []
    for i, steps in enumerate(lengths):
        camera = np.repeat(np.linspace(0, 250, steps + 1, dtype=np.uint8)[:, None, None, None], 32, 1).repeat(32, 2).repeat(3, 3)
        pos = rng.uniform(-1, 1, (steps + 1, 2)).astype(np.float32)
        actions = rng.integers(0, [3, 2], (steps, 2))
        truth.append((camera, pos, actions))
        buffers.append(EpisodeBuffer(id=i, seed=100 + i, observations={"camera": camera, "pos": pos}, actions=actions,
                                     rewards=list(rng.normal(size=steps)), terminations=[False] * (steps - 1) + [True],
                                     truncations=[False] * steps))
    storage.update_episodes(buffers)
    return truth


def test_reads_episodes_without_their_final_observation(tmp_path):
    truth = _write(tmp_path / "pointmaze-v0")
    assert dataset_format(tmp_path / "pointmaze-v0") == "minari"
    with h5py.File(tmp_path / "pointmaze-v0/data/main_data.hdf5") as file:
        assert sorted(file) == ["episode_0", "episode_1"] and len(file["episode_0/observations/pos"]) == 5
    demos, info = load_dataset(tmp_path / "pointmaze-v0")
    assert [(e.start, e.length, e.seed) for e in info.episodes] == [(0, 4, 100), (4, 6, 101)]
    np.testing.assert_array_equal(demos.actions, np.concatenate([a for _, _, a in truth]))
    np.testing.assert_array_equal(demos.observations["pos"], np.concatenate([p[:-1] for _, p, _ in truth]))
    camera = np.concatenate([c[:-1] for c, _, _ in truth]).astype(int)
    assert np.abs(demos.observations["camera"].astype(int) - camera).max() <= 3  # JPEG, as Minari stores images
    assert info.observation_space == OBS and info.action_space == ACTIONS and info.spaces_from == "file"
    assert info.env_name is None  # written without an env: `stochact eval` will ask for --env


def test_env_spec_names_the_env_and_bad_folders_are_rejected(tmp_path):
    _write(tmp_path / "named")
    metadata_path = tmp_path / "named/data/metadata.json"
    metadata = json.loads(metadata_path.read_text())
    spec = {"id": "stochact/Reach-v0", "entry_point": "stochact.envs.arm:ReachEnv", "kwargs": {"obs_mode": "state"}}
    metadata_path.write_text(json.dumps({**metadata, "env_spec": json.dumps(spec)}))
    _, info = load_dataset(tmp_path / "named/data/main_data.hdf5")
    assert info.env_name == "stochact/Reach-v0" and info.env_kwargs == {"obs_mode": "state"}

    metadata_path.write_text(json.dumps({**metadata, "data_format": "nope"}))
    with pytest.raises(ValueError, match="Minari cannot open it"):
        load_dataset(tmp_path / "named")

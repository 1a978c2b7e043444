"""Streaming HDF5 datasets: reads match the in-memory arrays, training matches in-memory training, the budget."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.data.batches import GlobalBatches
from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import DemoWriter, load_demonstrations
from stochact.data.streaming import (
    StreamingConfig,
    StreamingDemonstrations,
    dataset_nbytes,
    load_streaming,
    load_training_data,
    parse_size,
)
from stochact.training.validation import ValidationConfig

IMAGE = spaces.Box(0, 255, (6, 6, 3), np.uint8)
VECTOR = spaces.Box(-5.0, 5.0, (3,), np.float32)
ACTIONS = spaces.Box(-1.0, 1.0, (2,), np.float32)


def _write(path, observation_space, lengths=(7, 1, 12, 5), seed=0):
    rng = np.random.default_rng(seed)
    with DemoWriter(path, "none", observation_space=observation_space, action_space=ACTIONS) as writer:
        for length in lengths:
            observations = [observation_space.sample() for _ in range(length)]
            actions = rng.uniform(-1, 1, (length, 2)).astype(np.float32)
            writer.add_episode(observations, actions, np.zeros(length), seed=None, mode=None, success=True)
    return path


@pytest.fixture
def dict_dataset(tmp_path):
    return _write(tmp_path / "dict.hdf5", spaces.Dict({"image": IMAGE, "state": VECTOR}))


def test_reads_match_the_loaded_arrays_in_the_order_asked(dict_dataset, tmp_path):
    loaded, _ = load_demonstrations(dict_dataset)
    streamed, info = load_streaming(dict_dataset)
    assert streamed.image_keys == ["image"] and len(streamed) == len(loaded) == 25
    index = torch.tensor([24, 3, 3, 7, 0, 8, 19, 8, 6])  # unsorted, repeated, across demo boundaries
    observations, actions = streamed[index]
    for key in ("image", "state"):
        np.testing.assert_array_equal(observations[key], loaded.observations[key][index])
    np.testing.assert_array_equal(actions, loaded.actions[index])

    image_only = _write(tmp_path / "box.hdf5", IMAGE, lengths=(4, 6))
    observations, _ = load_streaming(image_only)[0][torch.tensor([9, 0, 5, 4])]
    np.testing.assert_array_equal(observations, load_demonstrations(image_only)[0].observations[[9, 0, 5, 4]])


def test_pickled_copies_open_their_own_file(dict_dataset):
    streamed, _ = load_streaming(dict_dataset)
    first = streamed[torch.tensor([2, 11])]
    copy = pickle.loads(pickle.dumps(streamed))  # what a spawned DataLoader worker receives
    assert copy._file is None
    np.testing.assert_array_equal(copy[torch.tensor([2, 11])][0]["image"], first[0]["image"])
    streamed.close()
    copy.close()


@pytest.mark.parametrize("num_workers", [0, 1])
def test_streamed_training_equals_in_memory_training(dict_dataset, num_workers):
    _, info = load_demonstrations(dict_dataset)
    weights, losses = [], []
    for demos in (load_demonstrations(dict_dataset)[0], load_streaming(dict_dataset)[0]):
        policy = stochact.make_policy(
            "independent", info.observation_space, info.action_space, cnn_channels=(4,), trunk_sizes=(16,),
            feature_dim=8, hidden_sizes=(16,), random_shift=1,
        )
        history = stochact.train(
            policy, demos, steps=4, batch_size=8, progress=False, streaming=StreamingConfig(num_workers=num_workers),
            validation=ValidationConfig(fraction=0.25, every=2), episode_index=info.episode_index(),
        )
        weights.append(policy.state_dict())
        losses.append([record["val_loss"] for record in history if "val_loss" in record])
    assert len(losses[0]) == 3 and losses[0] == losses[1]  # held-out episodes read from the file score the same
    assert weights[0].keys() == weights[1].keys()
    for name in weights[0]:
        assert torch.equal(weights[0][name], weights[1][name]), name


def test_memory_budget_chooses_streaming(dict_dataset, tmp_path):
    size = dataset_nbytes(dict_dataset)
    assert size == 25 * (6 * 6 * 3 + 3 * 4 + 2 * 4)
    assert isinstance(load_training_data(dict_dataset, memory_budget=size)[0], Demonstrations)
    assert isinstance(load_training_data(dict_dataset, memory_budget=size - 1)[0], StreamingDemonstrations)
    assert isinstance(load_training_data(dict_dataset, streaming=True, memory_budget=10 * size)[0], StreamingDemonstrations)
    assert isinstance(load_training_data(dict_dataset, streaming=False, memory_budget=0)[0], Demonstrations)
    folder = tmp_path / "lerobot"
    (folder / "meta").mkdir(parents=True)
    (folder / "meta" / "info.json").write_text("{}")
    with pytest.raises(ValueError, match="streaming reads robomimic-layout HDF5 files only"):
        load_training_data(folder, streaming=True)


def test_parse_size():
    assert parse_size("8G") == 8 * 1024**3
    assert parse_size("1.5 GiB") == 3 * 1024**3 // 2
    assert parse_size("512M") == 512 * 1024**2
    assert parse_size("1000") == 1000
    with pytest.raises(ValueError, match="like 8G"):
        parse_size("lots")


def _seeded(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_global_batches_split_one_draw_between_processes():
    single = list(GlobalBatches(50, 12, 3, _seeded(4)))
    shards = [list(GlobalBatches(50, 12, 3, _seeded(4), rank=r, world_size=3)) for r in range(3)]
    for step, batch in enumerate(single):
        assert torch.equal(torch.cat([shard[step] for shard in shards]), batch)
    assert not torch.equal(single[0], single[1])
    follower = _seeded(4)  # what train keeps in step with the loader's copy, for checkpoints
    assert all(torch.equal(GlobalBatches(50, 12, 3, _seeded(0)).draw(follower), batch) for batch in single)
    windows = next(iter(GlobalBatches(50, 12, 1, _seeded(0), window=4))).reshape(3, 4)
    assert (windows.diff(dim=1) == 1).all() and windows.max() < 50
    with pytest.raises(ValueError, match="multiple of the 5 processes"):
        GlobalBatches(50, 12, 1, _seeded(0), world_size=5)
    with pytest.raises(ValueError, match="window must divide"):
        GlobalBatches(50, 12, 1, _seeded(0), window=5)

"""Held-out episodes, the validation loss, and which checkpoint is kept as best."""

import json

import numpy as np
import pytest

import stochact
from stochact.data.collect import collect
from stochact.data.hdf5 import load_demonstrations
from stochact.training.validation import ValidationConfig, split_episodes
from tests.gridworld import make_grid_expert


def test_whole_episodes_are_held_out():
    episode_index = np.repeat(np.arange(20), np.arange(3, 23))  # 20 episodes of 3..22 steps
    train_rows, held_out = split_episodes(episode_index, 0.1, seed=0)
    assert len(np.unique(episode_index[held_out])) == 2
    assert not set(episode_index[held_out]) & set(episode_index[train_rows])
    assert sorted([*train_rows, *held_out]) == list(range(len(episode_index)))
    again, other_seed = split_episodes(episode_index, 0.1, seed=0)[1], split_episodes(episode_index, 0.1, seed=1)[1]
    assert np.array_equal(again, held_out) and not np.array_equal(other_seed, held_out)
    assert len(split_episodes(episode_index, 0.01, seed=0)[1]) > 0  # at least one episode
    assert len(split_episodes(episode_index, 0.0, seed=0)[1]) == 0


@pytest.mark.parametrize("config", [dict(fraction=1.0), dict(every=0), dict(fraction=0.0)])
def test_bad_configs_are_rejected(config):
    with pytest.raises(ValueError):
        ValidationConfig(**config)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    path = tmp_path_factory.mktemp("grid") / "grid.hdf5"
    collect("tests.gridworld:GridWorld-v0", 10, out=path, expert_fn=make_grid_expert, progress=False)
    return load_demonstrations(path)


def test_validation_needs_the_episodes(grid):
    demos, info = grid
    policy = stochact.make_policy("independent", info.observation_space, info.action_space)
    with pytest.raises(ValueError, match="pass episode_index"):
        stochact.train(policy, demos, steps=2, progress=False, validation=ValidationConfig())


def test_rollouts_pick_the_most_successful_checkpoint(grid, tmp_path):
    demos, info = grid
    policy = stochact.make_policy("autoregressive", info.observation_space, info.action_space, hidden_sizes=(32,))
    validation = ValidationConfig(
        fraction=0.2, every=10, rollout_env="tests.gridworld:GridWorld-v0", rollout_every=10, rollout_episodes=4
    )
    history = stochact.train(
        policy, demos, steps=40, batch_size=16, progress=False, episode_index=info.episode_index(), validation=validation,
        checkpoint_dir=tmp_path,
    )
    rolled_out = [r for r in history if "val_success" in r]
    assert [r["step"] for r in rolled_out] == [9, 19, 29, 39]
    best = json.loads((tmp_path / "best" / "best.json").read_text())
    assert best["criterion"] == "val_success" and best["val_success"] == max(r["val_success"] for r in rolled_out)
    expected = min(rolled_out, key=lambda r: (-r["val_success"], r["val_loss"], r["step"]))  # ties: lower loss, earlier
    assert best["step"] == expected["step"]
    assert stochact.load_policy(tmp_path / "best").method == "autoregressive"

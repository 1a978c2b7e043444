"""robomimic's own dataset utilities read a file written by `stochact collect`: the same observations and actions.

Runs where robomimic 0.3.0 is installed (its own venv: docs/peers.md); skipped elsewhere.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

FileUtils = pytest.importorskip(
    "robomimic.utils.file_utils", reason="robomimic is not installed (it needs its own venv: docs/peers.md)"
)
ObsUtils = pytest.importorskip("robomimic.utils.obs_utils")
SequenceDataset = pytest.importorskip("robomimic.utils.dataset").SequenceDataset

from stochact.cli import app  # noqa: E402
from stochact.data.hdf5 import ARRAY_OBS_KEY, load_demonstrations  # noqa: E402

pytestmark = pytest.mark.peers

REACH_IMAGE = {"obs_mode": "image", "image_size": 24}
"""A camera image (robomimic's rgb modality) beside low-dim keys, and MultiDiscrete actions."""


def _collect(tmp_path, task: str, env_kwargs: dict, episodes: int = 2):
    path = tmp_path / f"{task.split('/')[-1]}.hdf5"
    result = CliRunner().invoke(app, [
        "collect", task, "--episodes", str(episodes), "--out", str(path), "--env-kwargs", json.dumps(env_kwargs),
        "--no-progress",
    ])
    assert result.exit_code == 0, result.output
    return path


def _modalities(observation_keys, images=()):
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {
        "low_dim": [k for k in observation_keys if k not in images], "rgb": list(images),
    }})


@pytest.mark.parametrize(("task", "env_kwargs", "images"), [
    ("stochact/Reach-v0", REACH_IMAGE, ("image",)),
    ("stochact/DriveStraight-v0", {}, ()),
])
def test_robomimic_reads_our_observations_and_actions(tmp_path, task, env_kwargs, images):
    path = _collect(tmp_path, task, env_kwargs)
    demos, info = load_demonstrations(path)
    ours = demos.observations if isinstance(demos.observations, dict) else {ARRAY_OBS_KEY: demos.observations}
    keys = sorted(ours)
    _modalities(keys, images)

    assert FileUtils.get_env_metadata_from_dataset(str(path)) == info.env_args
    shapes = FileUtils.get_shape_metadata_from_dataset(str(path), all_obs_keys=keys)
    assert shapes["ac_dim"] == demos.actions.shape[1]
    assert shapes["use_images"] == bool(images)
    for key in keys:  # robomimic reports images channels-first, as its encoders take them
        height_width_channels = ours[key].shape[1:]
        expected = (height_width_channels[2], *height_width_channels[:2]) if key in images else height_width_channels
        assert tuple(shapes["all_shapes"][key]) == expected

    for cache_mode in ("all", None):  # in memory, and read from the file per item (SWMR, robomimic's default)
        dataset = SequenceDataset(
            hdf5_path=str(path), obs_keys=keys, dataset_keys=("actions", "rewards", "dones"), hdf5_cache_mode=cache_mode,
        )  # load_next_obs=True, robomimic's default
        assert len(dataset) == len(demos)
        for episode in info.episodes:
            for t in range(episode.length):
                item = dataset[episode.start + t]
                np.testing.assert_array_equal(item["actions"][0], demos.actions[episode.start + t].astype(np.float32))
                for key in keys:
                    np.testing.assert_array_equal(item["obs"][key][0], ours[key][episode.start + t])
                    if t + 1 < episode.length:  # the next observation, within the episode
                        np.testing.assert_array_equal(item["next_obs"][key][0], ours[key][episode.start + t + 1])
                assert item["dones"][0] == (t == episode.length - 1)
        dataset.close_and_delete_hdf5_handle()

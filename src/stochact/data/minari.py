"""Minari datasets in a local folder, read through Minari's own storage classes (no JAX, no download).

A Minari dataset folder holds `data/metadata.json` (spaces serialised by Minari, the env's EnvSpec as JSON)
and `data/main_data.hdf5` with one `episode_<i>` group per episode: `observations` (T + 1 entries, the last
one after the final action), `actions`, `rewards`, `terminations`, `truncations` (T each); images are JPEG
bytes. stochact keeps the T observations each action was taken in, as in its own HDF5 files.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from gymnasium import spaces

from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import DatasetInfo, EpisodeInfo, GYM_ENV_TYPE, _cast_actions

METADATA_FILE = "metadata.json"


def minari_data_dir(path: str | os.PathLike) -> Path | None:
    """The folder holding metadata.json for a dataset folder, its data/ folder, or a file inside it; else None."""
    path = Path(path)
    folder = path.parent if path.is_file() else path
    for candidate in (folder, folder / "data"):
        if (candidate / METADATA_FILE).is_file():
            return candidate
    return None


def load_minari(path: str | os.PathLike) -> tuple[Demonstrations, DatasetInfo]:
    """Every episode of a local Minari dataset (HDF5 or Arrow storage), in episode-id order."""
    try:
        from minari.dataset.minari_storage import MinariStorage
    except ImportError:
        raise ValueError("reading Minari datasets needs the minari package: pip install 'stochact[formats]'") from None

    data_dir = minari_data_dir(path)
    if data_dir is None:
        raise FileNotFoundError(f"{path} is not a Minari dataset: no {METADATA_FILE} in it or in its data/ folder")
    metadata = json.loads((data_dir / METADATA_FILE).read_text())
    try:
        storage = MinariStorage.read(data_dir)
    except Exception as err:  # Minari raises assertion, gymnasium and h5py errors alike for a foreign env or bad file
        raise ValueError(f"{data_dir}: Minari cannot open it: {str(err).splitlines()[0] if str(err) else type(err).__name__}") from None
    obs_space, action_space = storage.observation_space, storage.action_space
    if isinstance(action_space, (spaces.Dict, spaces.Tuple)) or isinstance(obs_space, spaces.Tuple):
        raise ValueError(f"{data_dir}: stochact reads Box, Discrete, MultiDiscrete or MultiBinary actions and Box or Dict observations")
    ids = range(storage.total_episodes)
    if not ids:
        raise ValueError(f"{data_dir} holds no episodes")
    observation_parts, action_parts, episodes = [], [], []
    start = 0
    for episode, meta in zip(storage.get_episodes(ids), storage.get_episode_metadata(ids)):
        actions = np.asarray(episode["actions"])
        steps = len(actions)
        observations = episode["observations"]
        observation_parts.append({k: np.asarray(v)[:steps] for k, v in observations.items()} if isinstance(observations, dict) else np.asarray(observations)[:steps])
        action_parts.append(actions.reshape(steps, -1))
        seed = meta.get("seed")
        episodes.append(EpisodeInfo(f"episode_{episode['id']}", start, steps, None if seed is None else int(seed), None, None, None))
        start += steps
    if isinstance(obs_space, spaces.Dict):
        observations = {key: np.concatenate([part[key] for part in observation_parts]) for key in obs_space.spaces}
    else:
        observations = np.concatenate(observation_parts)
    env_spec = json.loads(metadata["env_spec"]) if metadata.get("env_spec") else {}
    info = DatasetInfo(
        path=data_dir,
        env_name=env_spec.get("id"),
        env_kwargs=dict(env_spec.get("kwargs") or {}),
        env_type=GYM_ENV_TYPE if env_spec else None,
        observation_space=obs_space,
        action_space=action_space,
        spaces_from="file",
        episodes=tuple(episodes),
    )
    actions = _cast_actions(np.concatenate(action_parts), action_space, data_dir)
    return Demonstrations(observations, actions), info

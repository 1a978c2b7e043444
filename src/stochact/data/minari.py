"""Minari datasets in a local folder, read through Minari's own storage classes (no JAX, no download).

A Minari dataset folder holds `data/metadata.json` (spaces serialised by Minari, the env's EnvSpec as JSON)
and `data/main_data.hdf5` with one `episode_<i>` group per episode: `observations` (T + 1 entries, the last
one after the final action), `actions`, `rewards`, `terminations`, `truncations` (T each); images are JPEG
bytes. stochact keeps the T observations each action was taken in, as in its own HDF5 files.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from gymnasium import spaces

from stochact.data.checks import (
    Budget,
    check_array_decl,
    check_finite,
    check_hdf5_links,
    check_image_size,
    check_lengths,
    check_space,
    check_type,
    load_json,
    parse_json,
)
from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import DatasetInfo, EpisodeInfo, GYM_ENV_TYPE, _cast_actions
from stochact.model.spaces import MAX_SPACE_SIZE, preview

METADATA_FILE = "metadata.json"
HDF5_FILE = "main_data.hdf5"


def minari_data_dir(path: str | os.PathLike) -> Path | None:
    """The folder holding metadata.json for a dataset folder, its data/ folder, or a file inside it; else None."""
    path = Path(path)
    folder = path.parent if path.is_file() else path
    for candidate in (folder, folder / "data"):
        if (candidate / METADATA_FILE).is_file():
            return candidate
    return None


def load_minari(
    path: str | os.PathLike, *, allow_external: bool = False, memory_budget: int | Budget | None = None
) -> tuple[Demonstrations, DatasetInfo]:
    """Every episode of a local Minari dataset (HDF5 or Arrow storage), in episode-id order.

    The metadata must store both spaces: the env named by its env_spec is never built (that would import its
    entry point). The spaces' sizes are checked before Minari builds them, an HDF5 file's nodes and sizes before
    Minari reads them (see `stochact.data.checks`), and each episode must hold one observation more than actions.
    """
    try:
        from minari.dataset.minari_storage import MinariStorage
    except ImportError:
        raise ValueError("reading Minari datasets needs the minari package: pip install 'stochact[formats]'") from None

    data_dir = minari_data_dir(path)
    if data_dir is None:
        raise FileNotFoundError(f"{path} is not a Minari dataset: no {METADATA_FILE} in it or in its data/ folder")
    where = data_dir / METADATA_FILE
    budget = Budget.of(memory_budget)
    metadata = check_type(where, "the document", load_json(where), dict)
    for key in ("observation_space", "action_space"):
        description = check_type(where, key, metadata.get(key), str)
        _check_space_description(where, key, parse_json(description, f"{where}: {key}"))
    check_type(where, "total_episodes", metadata.get("total_episodes", 0), int)
    if metadata.get("data_format") == "hdf5":
        _check_hdf5_storage(data_dir / HDF5_FILE, budget, allow_external)
    try:
        storage = MinariStorage.read(data_dir)
    except Exception as err:  # Minari raises assertion, gymnasium and h5py errors alike for a foreign env or bad file
        raise ValueError(f"{data_dir}: Minari cannot open it: {str(err).splitlines()[0] if str(err) else type(err).__name__}") from None
    obs_space, action_space = storage.observation_space, storage.action_space
    if isinstance(action_space, (spaces.Dict, spaces.Tuple)) or isinstance(obs_space, spaces.Tuple):
        raise ValueError(f"{data_dir}: stochact reads Box, Discrete, MultiDiscrete or MultiBinary actions and Box or Dict observations")
    check_space(where, "observation_space", obs_space)
    check_space(where, "action_space", action_space)
    ids = range(storage.total_episodes)
    if not ids:
        raise ValueError(f"{data_dir} holds no episodes")
    observation_parts, action_parts, episodes = [], [], []
    start = 0
    try:
        for episode, meta in zip(storage.get_episodes(ids), storage.get_episode_metadata(ids)):
            name = f"episode_{episode['id']}"
            actions = np.asarray(episode["actions"])
            steps = len(actions)
            observations = episode["observations"]
            parts = {k: np.asarray(v) for k, v in observations.items()} if isinstance(observations, dict) else {None: np.asarray(observations)}
            if isinstance(obs_space, spaces.Dict) and set(parts) != set(obs_space.spaces):
                raise ValueError(f"{data_dir}: {name} has observations {sorted(parts)}, the space {sorted(obs_space.spaces)}")
            # Minari stores the observation after the last action too: T + 1 observations for T actions.
            check_lengths(data_dir, {f"{name} actions + 1": steps + 1, **{f"{name} observations {k or ''}".rstrip(): len(v) for k, v in parts.items()}})
            for key, values in parts.items():
                check_finite(data_dir, f"{name} observations {key or ''}".rstrip(), values)
            check_finite(data_dir, f"{name} actions", actions)
            observation_parts.append({k: v[:steps] for k, v in parts.items()})
            action_parts.append(actions.reshape(steps, -1))
            seed = meta.get("seed")
            episodes.append(EpisodeInfo(name, start, steps, None if seed is None else int(seed), None, None, None))
            start += steps
    except (KeyError, OSError, RuntimeError, TypeError, AssertionError) as err:  # Minari's answers to a damaged episode
        raise ValueError(f"{data_dir}: an episode is damaged: {str(err).splitlines()[0] if str(err) else type(err).__name__}") from None
    keys = list(obs_space.spaces) if isinstance(obs_space, spaces.Dict) else [None]
    joined = {key: np.concatenate([part[key] for part in observation_parts]) for key in keys}
    observations = joined if isinstance(obs_space, spaces.Dict) else joined[None]
    env_spec = check_type(where, "env_spec", parse_json(metadata["env_spec"], f"{where}: env_spec"), dict) if metadata.get("env_spec") else {}
    info = DatasetInfo(
        path=data_dir,
        env_name=check_type(where, "env_spec id", env_spec.get("id"), str) if env_spec.get("id") is not None else None,
        env_kwargs=dict(check_type(where, "env_spec kwargs", env_spec.get("kwargs") or {}, dict)),
        env_type=GYM_ENV_TYPE if env_spec else None,
        observation_space=obs_space,
        action_space=action_space,
        spaces_from="file",
        episodes=tuple(episodes),
    )
    actions = _cast_actions(np.concatenate(action_parts), action_space, data_dir)
    return Demonstrations(observations, actions), info


def _check_space_description(where: Path, field: str, description: Any, depth: int = 0) -> None:
    """Bound what a serialised Minari space asks Minari to build: shapes and category counts, nesting depth."""
    check_type(where, field, description, dict)
    if depth > 16:
        raise ValueError(f"{where}: {field} nests spaces more than 16 deep")
    shape = description.get("shape")
    if shape is not None:
        sizes = check_type(where, f"{field} shape", shape, list)
        if any(isinstance(n, bool) or not isinstance(n, int) or n < 0 for n in sizes) or np.prod(sizes, dtype=float) > MAX_SPACE_SIZE:
            raise ValueError(f"{where}: {field} shape {preview(shape)} is not a list of sizes of at most {MAX_SPACE_SIZE} elements")
    for key in ("n", "nvec"):
        counts = description.get(key)
        counts = counts if isinstance(counts, list) else [] if counts is None else [counts]
        if len(counts) > MAX_SPACE_SIZE or any(isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= MAX_SPACE_SIZE for n in counts):
            raise ValueError(f"{where}: {field} {key} {preview(description.get(key))} is not a count of at most {MAX_SPACE_SIZE}")
    subspaces = description.get("subspaces")
    for name, sub in (subspaces.items() if isinstance(subspaces, dict) else enumerate(subspaces) if isinstance(subspaces, list) else ()):
        _check_space_description(where, f"{field} {name}", sub, depth + 1)


def _check_hdf5_storage(path: Path, budget: Budget, allow_external: bool) -> None:
    """Before Minari reads `path`: only its own bytes (no external links or storage), every dataset's declared size
    charged to the budget and backed by stored bytes, and JPEG frames no larger than image sides allow."""
    if not path.is_file():
        raise FileNotFoundError(f"Minari data file {path} does not exist")
    try:
        with h5py.File(path, "r") as file:
            check_hdf5_links(file, path, allow_external)
            datasets: list[tuple[str, h5py.Dataset]] = []
            file.visititems(lambda name, node: datasets.append((name, node)) if isinstance(node, h5py.Dataset) else None)
            for name, node in datasets:
                compressed = node.id.get_create_plist().get_nfilters() > 0
                check_array_decl(path, name, node.shape, node.dtype, budget, stored_bytes=node.id.get_storage_size(), compressed=compressed)
                if h5py.check_vlen_dtype(node.dtype) is bytes:
                    _check_jpeg_sizes(path, name, node)
    except (KeyError, OSError, RuntimeError) as err:  # h5py's answers to a damaged link, header or chunk
        raise ValueError(f"{path} is damaged or incomplete: {str(err).splitlines()[0] if str(err) else err!r}") from None


def _check_jpeg_sizes(path: Path, name: str, node: h5py.Dataset) -> None:
    from PIL import Image, UnidentifiedImageError

    for index, encoded in enumerate(np.asarray(node[()]).reshape(-1)):
        try:
            width, height = Image.open(io.BytesIO(encoded)).size  # the header only; nothing is decoded
        except (UnidentifiedImageError, OSError, TypeError, Image.DecompressionBombError) as err:
            raise ValueError(f"{path}: {name}[{index}] is not a readable image: {err}") from None
        check_image_size(path, f"{name}[{index}]", height, width)

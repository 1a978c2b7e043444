"""One entry point for every dataset format stochact reads, chosen by what the path holds.

- a LeRobot v3.0 folder (`meta/info.json`): `stochact.data.lerobot`
- a Minari dataset (`metadata.json` in the folder or its `data/`): `stochact.data.minari`
- anything else: robomimic-layout HDF5 (`stochact.data.hdf5`)
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Collection, Literal

from stochact.data.checks import Budget
from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import DatasetInfo, load_demonstrations

Format = Literal["hdf5", "lerobot", "minari"]


def dataset_format(path: str | os.PathLike) -> Format:
    from stochact.data.lerobot import is_lerobot_dataset
    from stochact.data.minari import minari_data_dir

    path = Path(path)
    if path.is_dir() and is_lerobot_dataset(path):
        return "lerobot"
    if path.exists() and minari_data_dir(path) is not None:
        return "minari"
    if path.is_dir():
        raise ValueError(
            f"{path} is a folder but neither a LeRobot v3.0 dataset (meta/info.json) nor a Minari dataset "
            "(data/metadata.json); a robomimic-layout dataset is an .hdf5 file"
        )
    return "hdf5"


def load_dataset(
    path: str | os.PathLike,
    *,
    use_env: bool = True,
    max_side: int | None = None,
    trusted_modules: Collection[str] = (),
    allow_external: bool = False,
    memory_budget: int | Budget | None = None,
) -> tuple[Demonstrations, DatasetInfo]:
    """Read any supported dataset. `max_side` shrinks LeRobot video frames while decoding (others keep theirs).

    Every reader applies `stochact.data.checks`: an env id of an untrusted module is refused rather than imported
    (`trusted_modules`, `stochact.envs.trust`), no byte outside the dataset is read (`allow_external` lets an HDF5
    file's external links and storage through), and its arrays may declare at most `memory_budget` bytes.
    """
    kind = dataset_format(path)
    budget = Budget.of(memory_budget)
    if kind == "lerobot":
        from stochact.data.lerobot import load_lerobot

        return load_lerobot(path, max_side=max_side, use_env=use_env, trusted_modules=trusted_modules, memory_budget=budget)
    if kind == "minari":
        from stochact.data.minari import load_minari

        return load_minari(path, allow_external=allow_external, memory_budget=budget)
    return load_demonstrations(
        path, use_env=use_env, trusted_modules=trusted_modules, allow_external=allow_external, memory_budget=budget
    )

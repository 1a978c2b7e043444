"""Demonstrations whose images stay in the HDF5 file and are read batch by batch: datasets larger than memory.

Images (uint8 (T, H, W, C), nearly all of an image dataset's bytes) are read by `DataLoader` worker processes
ahead of each training step, and stay uint8 until the model's first layer. Everything else is held in memory:
actions and low-dimensional observations (a few numbers per sample) are what the normalisation statistics and
action bins are fitted on, so a streamed dataset trains exactly like the same dataset loaded whole.

Reads are sorted within a batch (HDF5 then moves forward through the file), a sample drawn twice is read once, and
consecutive samples are read as one slice.
Each process opens its own h5py handle on its first read and never hands it on: an HDF5 handle must not cross
fork, where parent and child would share one file state.

`load_training_data` picks in memory or streaming from the dataset's decoded size and a memory budget.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Collection, Iterable, Iterator

import h5py
import numpy as np
import torch
from gymnasium import spaces
from torch.utils.data import DataLoader, Dataset

from stochact.data.checks import check_hdf5_links, default_memory_budget, parse_size
from stochact.data.demonstrations import Demonstrations
from stochact.data.formats import dataset_format, load_dataset
from stochact.data.hdf5 import DatasetInfo, _open_hdf5, is_image, load_demonstrations, read_dataset
from stochact.model.spaces import ActionSpec, Observation, ObservationSpec

__all__ = ["StreamingConfig", "StreamingDemonstrations", "default_memory_budget", "load_training_data", "parse_size"]


@dataclass(frozen=True)
class StreamingConfig:
    """How a streamed dataset is read during training."""

    num_workers: int = 2
    """Reader processes, each with its own HDF5 handle; 0 reads in the training process."""
    prefetch_factor: int = 4
    """Batches each worker reads ahead."""
    window: int = 1
    """Consecutive samples per draw (`GlobalBatches`): larger reads, but correlated samples within a batch and a
    different draw than in memory; 1 (independent samples, sorted reads) trains exactly as in memory."""

    def __post_init__(self) -> None:
        if self.window < 1:
            raise ValueError(f"window must be >= 1 consecutive samples, got {self.window}")
        if self.num_workers < 0:
            raise ValueError(f"num_workers must be >= 0 (0: read in the training process), got {self.num_workers}")
        if self.prefetch_factor < 1:
            raise ValueError(f"prefetch_factor must be >= 1 batch per worker, got {self.prefetch_factor}")


def dataset_nbytes(path: str | os.PathLike, *, allow_external: bool = False) -> int:
    """Decoded size of a robomimic-layout file's observations and actions, as declared: what loading it whole
    takes. Only the file's own nodes are looked at (see `check_hdf5_links`); the reader checks the rest."""
    path = Path(path)
    total = 0
    with _open_hdf5(path, "r") as file:  # a missing or corrupt file: its one-line error
        try:
            check_hdf5_links(file, path, allow_external)
            data = file.get("data")
            for demo in data.values() if isinstance(data, h5py.Group) else ():
                obs = demo.get("obs") if isinstance(demo, h5py.Group) else None
                entries = [demo.get("actions"), *obs.values()] if isinstance(obs, h5py.Group) else []
                total += sum(entry.size * entry.dtype.itemsize for entry in entries if isinstance(entry, h5py.Dataset))
        except (KeyError, OSError, RuntimeError) as err:  # h5py's answers to a damaged link or header
            raise ValueError(f"{path} is damaged or incomplete: {str(err).splitlines()[0] if str(err) else err!r}") from None
    return total


class StreamingDemonstrations(Dataset):
    """N samples: images read from `path` on demand, actions and vector observations in memory.

    `self[index]` takes a tensor of sample indices and returns (observations in the env's layout, actions), as
    `Demonstrations` holds them. Picklable (the h5py handle is not part of its state), for spawned workers.
    """

    def __init__(self, path: Path, info: DatasetInfo, observations: dict[str, np.ndarray], actions: np.ndarray):
        self.path = path
        self.actions = actions
        self.array_obs = not isinstance(info.observation_space, spaces.Dict)
        self.image_keys = [key for key, values in observations.items() if is_image(values)]
        self.in_memory = {key: values for key, values in observations.items() if key not in self.image_keys}
        self.demo_names = [episode.name for episode in info.episodes]
        self.starts = np.array([episode.start for episode in info.episodes])
        self.image_shapes = {key: observations[key].shape[1:] for key in self.image_keys}
        self._file: h5py.File | None = None
        self._pid: int | None = None
        self._datasets: dict[tuple[str, int], h5py.Dataset] = {}

    def __len__(self) -> int:
        return len(self.actions)

    def __getitem__(self, index: torch.Tensor) -> tuple[Observation, np.ndarray]:
        index = np.asarray(index)
        unique, inverse = np.unique(index, return_inverse=True)  # sorted: reads move forward through the file
        observations = {key: values[index] for key, values in self.in_memory.items()}
        for key in self.image_keys:
            observations[key] = self._read_images(key, unique)[inverse]
        if self.array_obs:
            return next(iter(observations.values())), self.actions[index]
        return observations, self.actions[index]

    def vector_observations(self) -> dict[str | None, np.ndarray]:
        """What is held in memory as the encoder's vector inputs: {key (None for a non-Dict space): (N, n) float32}."""
        return {
            None if self.array_obs else key: values.reshape(len(values), -1).astype(np.float32)
            for key, values in self.in_memory.items()
        }

    def _read_images(self, key: str, samples: np.ndarray) -> np.ndarray:
        """Images of the sorted, distinct `samples`: one slice read per run of consecutive samples in one demo.

        Rows are read as slices, never as an h5py list selection, which costs ~12 ms a row here against 0.2 ms.
        """
        demos = np.searchsorted(self.starts, samples, side="right") - 1
        images = np.empty((len(samples), *self.image_shapes[key]), dtype=np.uint8)
        breaks = np.flatnonzero((np.diff(samples) != 1) | (np.diff(demos) != 0)) + 1
        for first, stop in zip([0, *breaks], [*breaks, len(samples)]):
            demo = demos[first]
            row = samples[first] - self.starts[demo]
            self._dataset(key, demo).read_direct(images, np.s_[row : row + stop - first], np.s_[first:stop])
        return images

    def _dataset(self, key: str, demo: int) -> h5py.Dataset:
        if self._file is None or self._pid != os.getpid():  # first read in this process (a forked copy included)
            self._file = h5py.File(self.path, "r")
            self._pid = os.getpid()
            self._datasets = {}
        if (key, demo) not in self._datasets:
            self._datasets[key, demo] = self._file[f"data/{self.demo_names[demo]}/obs/{key}"]
        return self._datasets[key, demo]

    def close(self) -> None:
        if self._file is not None and self._pid == os.getpid():
            self._file.close()
        self._file = None
        self._datasets = {}

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_file": None, "_pid": None, "_datasets": {}}

    def __repr__(self) -> str:
        return f"StreamingDemonstrations({len(self)} samples from {self.path}, images {self.image_keys} streamed)"


def load_streaming(
    path: str | os.PathLike,
    *,
    use_env: bool = True,
    trusted_modules: Collection[str] = (),
    allow_external: bool = False,
    memory_budget: int | None = None,
) -> tuple[StreamingDemonstrations, DatasetInfo]:
    """A robomimic-layout file with its images left on disk (everything else is read as `load_demonstrations`
    does, and only that is charged to `memory_budget`)."""
    observations, actions, info = read_dataset(
        path, use_env=use_env, images=False, trusted_modules=trusted_modules, allow_external=allow_external,
        memory_budget=memory_budget,
    )
    return StreamingDemonstrations(Path(path), info, observations, actions), info


def load_training_data(
    path: str | os.PathLike,
    *,
    streaming: bool | None = None,
    memory_budget: int | None = None,
    use_env: bool = True,
    trusted_modules: Collection[str] = (),
    allow_external: bool = False,
) -> tuple[Demonstrations | StreamingDemonstrations, DatasetInfo]:
    """The dataset in memory if its decoded size fits `memory_budget` bytes (default `default_memory_budget()`),
    else streamed; `streaming` True or False forces either. Only robomimic-layout HDF5 files stream. The same
    budget bounds what the reader may hold (`stochact.data.checks.Budget`), except that a load forced into
    memory (`streaming=False`) is bounded by `default_memory_budget()` only."""
    budget = default_memory_budget() if memory_budget is None else memory_budget
    if budget < 0:
        raise ValueError(f"memory budget must be >= 0 bytes, got {budget}")
    options = {"use_env": use_env, "trusted_modules": trusted_modules, "allow_external": allow_external,
               "memory_budget": None if streaming is False else budget}
    if dataset_format(path) != "hdf5":
        if streaming:
            raise ValueError(f"{path} is a {dataset_format(path)} dataset; streaming reads robomimic-layout HDF5 files only")
        return load_dataset(path, **options)
    if streaming is None:
        streaming = dataset_nbytes(path, allow_external=allow_external) > budget
    if streaming:
        return load_streaming(path, **options)
    return load_demonstrations(path, **options)


class _ModelBatch:
    """The DataLoader's collate step, run in the workers: validate a batch and convert it to the model's tensors
    (images stay uint8), as `Policy.observation_tensors` and `ActionSpec.to_model` do in the training process."""

    def __init__(self, obs_spec: ObservationSpec, action_spec: ActionSpec):
        self.obs_spec, self.action_spec = obs_spec, action_spec

    def __call__(self, batch: tuple[Observation, np.ndarray]) -> tuple[dict[str | None, torch.Tensor], torch.Tensor]:
        observations, actions = batch
        tensors = {key: torch.as_tensor(value) for key, value in self.obs_spec.batch(observations).items()}
        return tensors, torch.as_tensor(self.action_spec.to_model(actions))


def streamed_batches(
    demos: StreamingDemonstrations,
    obs_spec: ObservationSpec,
    action_spec: ActionSpec,
    sampler: Iterable[torch.Tensor],
    config: StreamingConfig,
    device: torch.device,
) -> Iterator[tuple[dict[str | None, torch.Tensor], torch.Tensor]]:
    """(observations, model-layout actions) on `device` for each index tensor `sampler` yields, in its order."""
    loader = DataLoader(
        demos,
        sampler=sampler,
        batch_size=None,  # the sampler yields whole batches of indices
        collate_fn=_ModelBatch(obs_spec, action_spec),
        num_workers=config.num_workers,
        prefetch_factor=config.prefetch_factor if config.num_workers else None,
        pin_memory=device.type == "cuda",
        generator=torch.Generator().manual_seed(0),  # the loader's worker seeds; keeps torch's global RNG untouched
    )
    try:
        for observations, actions in loader:
            yield {key: value.to(device, non_blocking=True) for key, value in observations.items()}, actions.to(device)
    finally:
        demos.close()

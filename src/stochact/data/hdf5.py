"""Demonstrations in robomimic's HDF5 layout: written episode by episode, read from any robomimic-style tool.

The schema (keys, shapes, dtypes, units, index order) is written down in docs/dataset-format.md.
In short::

    data/                      attrs: total (int), env_args (JSON {"env_name", "type", "env_kwargs"}, and
                                      "expert_options" where the demonstrator's settings were changed),
                                      observation_space / action_space (JSON, optional; stochact's own)
    data/demo_<i>/             attrs: num_samples (T), seed, mode, success, source (each optional on read)
    data/demo_<i>/obs/<key>    (T, ...) the observation *before* action t; uint8 images (T, H, W, C)
    data/demo_<i>/next_obs/<key>  (T, ...) the observation *after* action t (when the writer was given the last one)
    data/demo_<i>/actions      (T, action_dim)
    data/demo_<i>/rewards      (T,)
    data/demo_<i>/dones        (T,) 1 at the episode's last step
    mask/<filter_key>          optional, names of demos in a subset (robomimic's filter keys)

Crash safety: each episode is written to a temporary group outside `data/`, moved to `data/demo_<i>` once
complete, and the file is flushed, so a run killed at any point leaves a readable file holding every
finished episode, and `data/` holds only demos (robomimic's tools list every key there).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Collection, Literal, Mapping, Sequence

import h5py
import numpy as np
from gymnasium import spaces

from stochact.data.checks import (
    Budget,
    check_array_decl,
    check_env_args,
    check_finite,
    check_hdf5_links,
    check_image_size,
    check_lengths,
    check_space,
    parse_json,
)
from stochact.data.demonstrations import Demonstrations
from stochact.envs.trust import UnknownEnvError, make_env
from stochact.outputs import move_into_place, temporary_beside
from stochact.version import __version__
from stochact.model.spaces import ActionSpec, preview, space_from_json, space_to_json

GYM_ENV_TYPE = 2
"""robomimic's EnvType.GYM_TYPE: the env is built with `gymnasium.make(env_name, **env_kwargs)`."""

ARRAY_OBS_KEY = "observation"
"""The `obs/` key under which a non-dict (Box) observation is stored; robomimic always expects a dict."""

_DEMO_NAME = re.compile(r"^demo_(\d+)$")
_PARTIAL_NAME = "/_partial_demo"
_IMAGE_COMPRESSION = {"compression": "gzip", "compression_opts": 4}

Source = Literal["scripted", "human"]


# ----------------------------------------------------------------------------------------------- writer
class DemoWriter:
    """Appends episodes to a robomimic-layout HDF5 file, flushing each so an interrupted run keeps them.

    Use as a context manager. `observation_space`/`action_space`, when given, are stored in the file (so it
    can be trained on without the env) and every episode is checked against them. With `append=True` an
    existing file is extended (its env_args must match); otherwise the file is created or overwritten.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        env_name: str,
        env_kwargs: Mapping[str, Any] | None = None,
        source: Source = "scripted",
        *,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        append: bool = False,
        expert_options: Mapping[str, Any] | None = None,
    ):
        if source not in ("scripted", "human"):
            raise ValueError(f"source must be 'scripted' or 'human', got {source!r}")
        if not env_name:
            raise ValueError("env_name must be a non-empty gymnasium id (e.g. 'stochact/Reach-v0')")
        self.path = Path(path)
        self.env_args = {"env_name": env_name, "type": GYM_ENV_TYPE, "env_kwargs": dict(env_kwargs or {})}
        if expert_options:
            self.env_args["expert_options"] = dict(expert_options)
        self.source = source
        self.observation_space = observation_space
        self.action_space = action_space
        try:
            env_args_json = json.dumps(self.env_args)
        except TypeError as err:
            raise ValueError(f"env_kwargs must be JSON-serialisable, got {env_kwargs!r}: {err}") from None
        self._obs_layout: dict[str, tuple[tuple[int, ...], np.dtype]] | None = None  # key -> (shape, dtype)
        self._array_obs: bool | None = None

        self._replaces: Path | None = None  # the existing file (or link) this one replaces when it closes
        if append and self.path.is_symlink():
            raise ValueError(f"cannot append to {self.path}: it is a symbolic link; name the file itself")
        if append and self.path.exists():
            self._file = _open_hdf5(self.path, "r+")
            data = self._file.require_group("data")
            stored = json.loads(data.attrs.get("env_args", "{}"))
            if any(stored.get(key, {}) != self.env_args.get(key, {}) for key in ("env_kwargs", "expert_options")) or (
                stored.get("env_name") != env_name
            ):
                self._file.close()
                raise ValueError(
                    f"cannot append to {self.path}: it holds env_args {stored}, not {self.env_args}"
                )
            if _PARTIAL_NAME in self._file:  # left by a killed writer
                del self._file[_PARTIAL_NAME]
            existing = _demo_names(data)
            self.num_episodes = len(existing)
            self._next_index = int(existing[-1][len("demo_"):]) + 1 if existing else 0
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            # A new file is written in place, each episode flushed, so a killed run keeps every finished one. What
            # is already at the path (a dataset, or a planted link) is replaced only when the new file closes,
            # by a rename: until then it stays as it was, and a link is never written through.
            writing = self.path
            if self.path.exists() or self.path.is_symlink():
                self._replaces = self.path
                writing = temporary_beside(self.path, ".hdf5")
            try:
                self._file = h5py.File(writing, "w")
            except OSError as err:
                raise OSError(f"cannot write dataset {self.path}: {err}") from None
            data = self._file.create_group("data")
            data.attrs["env_args"] = _fixed_text(env_args_json)
            self.num_episodes = 0
            self._next_index = 0
        self._data = data
        data.attrs["stochact_version"] = _fixed_text(__version__)
        if observation_space is not None:
            data.attrs["observation_space"] = _fixed_text(json.dumps(_compact(space_to_json(observation_space))))
        if action_space is not None:
            data.attrs["action_space"] = _fixed_text(json.dumps(_compact(space_to_json(action_space))))
        self._update_total()
        self._file.flush()

    # The data group's `total` is the number of samples over all demos, as in robomimic.
    def _update_total(self) -> None:
        self._data.attrs["total"] = int(sum(self._data[name].attrs["num_samples"] for name in _demo_names(self._data)))

    def add_episode(
        self,
        observations: Sequence[Mapping[str, np.ndarray] | np.ndarray],
        actions: np.ndarray | Sequence,
        rewards: np.ndarray | Sequence[float],
        *,
        seed: int | None,
        mode: str | None,
        success: bool,
        final_observation: Mapping[str, np.ndarray] | np.ndarray | None = None,
    ) -> str:
        """Write one episode and flush; returns its group name (`demo_<i>`).

        `observations[t]` is the observation the action `actions[t]` was taken in (T of them). `rewards[t]`
        followed `actions[t]`. Given `final_observation` (the one after the last action), the episode also gets
        robomimic's `next_obs/`, which robomimic's SequenceDataset loads by default and its offline-RL
        algorithms train on; without it robomimic reads the file only with `load_next_obs=False`.
        """
        if self._file is None or not self._file.id.valid:
            raise ValueError(f"DemoWriter for {self.path} is closed")
        actions = np.asarray(actions)
        if actions.ndim == 1:
            actions = actions[:, None]  # (T,) -> (T, 1)
        rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
        steps = len(observations)
        if steps == 0:
            raise ValueError("an episode needs at least one step; got 0 observations")
        if actions.ndim != 2 or len(actions) != steps or len(rewards) != steps:
            raise ValueError(
                f"episode lengths disagree: {steps} observations, actions of shape {actions.shape}, "
                f"{len(rewards)} rewards; each must have T entries (actions (T, action_dim))"
            )
        obs = self._stack_observations(observations)
        actions = self._check_spaces(obs, actions)
        next_obs = None
        if final_observation is not None:
            final = self._stack_observations([final_observation])
            next_obs = {key: np.concatenate([values[1:], final[key]]) for key, values in obs.items()}

        with _ctrl_c_after_the_write():
            return self._write_episode(obs, next_obs, actions, rewards, steps, success, seed, mode)

    def _write_episode(
        self, obs: dict[str, np.ndarray], next_obs: dict[str, np.ndarray] | None, actions: np.ndarray,
        rewards: np.ndarray, steps: int, success: bool, seed: int | None, mode: str | None,
    ) -> str:
        if _PARTIAL_NAME in self._file:
            del self._file[_PARTIAL_NAME]
        group = self._file.create_group(_PARTIAL_NAME)
        _write_observations(group.create_group("obs"), obs)
        if next_obs is not None:
            _write_observations(group.create_group("next_obs"), next_obs)
        group.create_dataset("actions", data=actions)
        group.create_dataset("rewards", data=rewards)
        dones = np.zeros(steps, dtype=np.int64)
        dones[-1] = 1
        group.create_dataset("dones", data=dones)
        group.attrs["num_samples"] = steps
        group.attrs["success"] = bool(success)
        group.attrs["source"] = _fixed_text(self.source)
        if seed is not None:  # HDF5 attributes cannot be None: an unknown seed/mode is an absent attribute
            group.attrs["seed"] = int(seed)
        if mode is not None:
            group.attrs["mode"] = _fixed_text(str(mode))
        name = f"demo_{self._next_index}"
        self._file.move(_PARTIAL_NAME, f"data/{name}")  # the episode becomes visible only once complete
        self.num_episodes += 1
        self._next_index += 1
        self._update_total()
        self._file.flush()
        return name

    def _stack_observations(self, observations: Sequence) -> dict[str, np.ndarray]:
        array_obs = not isinstance(observations[0], Mapping)
        if self._array_obs is None:
            self._array_obs = array_obs
        elif self._array_obs != array_obs:
            raise ValueError("observations switched between dict and array across episodes")
        try:
            if array_obs:
                stacked = {ARRAY_OBS_KEY: np.stack([np.asarray(o) for o in observations])}
            else:
                keys = list(observations[0])
                stacked = {k: np.stack([np.asarray(o[k]) for o in observations]) for k in keys}
        except (KeyError, ValueError) as err:
            raise ValueError(f"observations within an episode must share keys and shapes: {err}") from None
        layout = {k: (v.shape[1:], v.dtype) for k, v in stacked.items()}
        if self._obs_layout is None:
            self._obs_layout = layout
        elif layout != self._obs_layout:
            raise ValueError(f"observation layout {layout} differs from the first episode's {self._obs_layout}")
        return stacked

    def _check_spaces(self, obs: dict[str, np.ndarray], actions: np.ndarray) -> np.ndarray:
        """Check the episode against the declared spaces; returns the actions in the action space's dtype."""
        if self.observation_space is not None:
            first = obs[ARRAY_OBS_KEY][0] if self._array_obs else {k: v[0] for k, v in obs.items()}
            if not self.observation_space.contains(first):
                raise ValueError(f"first observation {first!r} is outside the declared space {self.observation_space}")
        if self.action_space is None:
            return actions
        try:
            return _to_space_layout(actions, self.action_space)
        except ValueError as err:
            raise ValueError(f"episode rejected, actions do not fit {self.action_space}: {err}") from None

    def close(self) -> None:
        """Drop any half-written episode and close the file."""
        if self._file is not None and self._file.id.valid:
            if _PARTIAL_NAME in self._file:
                del self._file[_PARTIAL_NAME]
            written = Path(self._file.filename)
            self._file.close()
            if self._replaces is not None:
                move_into_place(written, self._replaces)

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


@contextlib.contextmanager
def _ctrl_c_after_the_write() -> Iterator[None]:
    """Hold a Ctrl-C (SIGINT) that arrives while an episode is written, and raise it once the episode is in the
    file. Python raises KeyboardInterrupt wherever the main thread happens to be, and inside h5py that can be a
    weakref callback, where the exception is printed and dropped: the writer would carry on as if never
    interrupted. Only where SIGINT has Python's default handler, and only in the main thread, where handlers live."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    received: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if received:
        raise KeyboardInterrupt


def _fixed_text(text: str) -> np.bytes_:
    """A string attribute stored at fixed length, inside the attribute itself. h5py would store a `str` in the
    file's global heap, and libhdf5 (2.0) loops forever reading a damaged global heap: files written here have
    none. Readers get bytes, which `json.loads` and `_attr` take as they are."""
    return np.bytes_(text.encode("utf-8"))


def _write_observations(group: h5py.Group, observations: dict[str, np.ndarray]) -> None:
    for key, values in observations.items():
        if is_image(values):  # one chunk per frame
            group.create_dataset(key, data=values, chunks=(1, *values.shape[1:]), **_IMAGE_COMPRESSION)
        else:
            group.create_dataset(key, data=values)


def _to_space_layout(actions: np.ndarray, space: spaces.Space) -> np.ndarray:
    """Validate (T, D) actions against `space` (ValueError naming the bad value) and return them as (T, D)
    in the space's dtype (float32 for a mixed Tuple space, whose actions are stored flat)."""
    spec = ActionSpec(space)
    flat = spec.from_model(spec.to_model(actions))
    return np.asarray(flat).reshape(len(actions), len(spec))


# ----------------------------------------------------------------------------------------------- reader
@dataclass(frozen=True)
class EpisodeInfo:
    """One demo's metadata; `start` indexes its first sample in the flat Demonstrations arrays."""

    name: str
    start: int
    length: int
    seed: int | None
    mode: str | None
    success: bool | None
    source: str | None


@dataclass(frozen=True)
class DatasetInfo:
    """What a dataset file says about its task, its episodes and its spaces."""

    path: Path
    env_name: str | None
    env_kwargs: dict[str, Any]
    env_type: int | None
    observation_space: spaces.Space
    action_space: spaces.Space
    spaces_from: Literal["file", "env", "data"]
    """Where the spaces came from: stored in the file, built from the env, or inferred from the data."""
    episodes: tuple[EpisodeInfo, ...] = field(default_factory=tuple)
    expert_options: dict[str, Any] = field(default_factory=dict)
    """Settings of the scripted demonstrator that differ from its defaults (`Expert.configure`)."""

    @classmethod
    def from_env_args(
        cls, path: Path, env_args: Mapping[str, Any], observation_space: spaces.Space, action_space: spaces.Space,
        spaces_from: str, episodes: Sequence[EpisodeInfo],
    ) -> DatasetInfo:
        """The info of a dataset whose task is described by robomimic-style `env_args`."""
        return cls(
            path=path,
            env_name=env_args.get("env_name"),
            env_kwargs=dict(env_args.get("env_kwargs") or {}),
            env_type=env_args.get("type"),
            observation_space=observation_space,
            action_space=action_space,
            spaces_from=spaces_from,
            episodes=tuple(episodes),
            expert_options=dict(env_args.get("expert_options") or {}),
        )

    @property
    def env_args(self) -> dict[str, Any]:
        """robomimic's env_args, as stored in the file."""
        env_args = {"env_name": self.env_name, "type": self.env_type, "env_kwargs": dict(self.env_kwargs)}
        return {**env_args, "expert_options": dict(self.expert_options)} if self.expert_options else env_args

    @property
    def num_samples(self) -> int:
        return sum(episode.length for episode in self.episodes)

    def episode_index(self) -> np.ndarray:
        """(N,) int array: the episode each sample belongs to."""
        return np.repeat(np.arange(len(self.episodes)), [episode.length for episode in self.episodes])


def load_demonstrations(
    path: str | os.PathLike,
    *,
    filter_key: str | None = None,
    use_env: bool = True,
    trusted_modules: Collection[str] = (),
    allow_external: bool = False,
    memory_budget: int | Budget | None = None,
) -> tuple[Demonstrations, DatasetInfo]:
    """Read every demo (or those in `mask/<filter_key>`) into flat arrays, in demo-number order.

    Spaces come from the file's stored spaces; else from the env (`gymnasium.make(env_name, **env_kwargs)`,
    when `use_env` and it is registered, or its `module:` is trusted: `stochact.envs.trust`); else they are
    inferred from the data (see docs/dataset-format.md). External links, external storage and virtual datasets
    are refused unless `allow_external`; the arrays may declare at most `memory_budget` bytes
    (`stochact.data.checks.Budget`).
    """
    observations, actions, info = read_dataset(
        path, filter_key=filter_key, use_env=use_env, trusted_modules=trusted_modules, allow_external=allow_external,
        memory_budget=memory_budget,
    )
    if not isinstance(info.observation_space, spaces.Dict):
        observations = next(iter(observations.values()))
    return Demonstrations(observations, actions), info


def read_dataset(
    path: str | os.PathLike,
    *,
    filter_key: str | None = None,
    use_env: bool = True,
    images: bool = True,
    trusted_modules: Collection[str] = (),
    allow_external: bool = False,
    memory_budget: int | Budget | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray, DatasetInfo]:
    """`load_demonstrations`' flat arrays as {obs key: array}, actions and info.

    With `images=False` image keys (uint8 (T, H, W, C)) are left in the file, each an empty (0, H, W, C) array
    here, for a reader that streams them (`stochact.data.streaming`), and are not charged to the memory budget.
    """
    path = Path(path)
    budget = Budget.of(memory_budget)
    with _open_hdf5(path, "r") as file:
        try:
            check_hdf5_links(file, path, allow_external)
            observations, actions, episodes, env_args, stored_spaces = _read_file(file, path, filter_key, images, budget)
        except (KeyError, OSError, RuntimeError) as err:  # h5py's answers to a damaged link, header or chunk
            raise ValueError(f"{path} is damaged or incomplete: {str(err).splitlines()[0] if str(err) else err!r}") from None

    try:
        obs_space, action_space, spaces_from = _resolve_spaces(
            env_args, stored_spaces, observations, actions, use_env, trusted_modules
        )
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None
    check_space(path, "observation space", obs_space)
    check_space(path, "action space", action_space)
    if not isinstance(obs_space, spaces.Dict):
        if len(observations) != 1:
            raise ValueError(f"{path}: observation space {obs_space} is not a Dict but obs/ holds {list(observations)}")
    elif set(observations) != set(obs_space.spaces):
        raise ValueError(
            f"{path}: obs/ keys {sorted(observations)} do not match the observation space's {sorted(obs_space.spaces)}"
        )
    actions = _cast_actions(actions, action_space, path)
    return observations, actions, DatasetInfo.from_env_args(path, env_args, obs_space, action_space, spaces_from, episodes)


def _open_hdf5(path: Path, mode: str) -> h5py.File:
    if mode == "r" and not path.exists():
        raise FileNotFoundError(f"dataset {path} does not exist")
    if path.is_dir():
        raise ValueError(f"dataset path {path} is a directory, expected an HDF5 file")
    try:
        return h5py.File(path, mode)
    except OSError as err:
        # h5py's messages are multi-line C traces; keep the first line only.
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ValueError(f"{path} is not a readable HDF5 file (corrupt or truncated?): {reason}") from None


def _demo_names(data: h5py.Group) -> list[str]:
    """demo_<i> groups in numeric order (demo_2 before demo_10); temporary and other names are skipped."""
    found = [(int(m.group(1)), name) for name in data.keys() if (m := _DEMO_NAME.match(name))]
    return [name for _, name in sorted(found)]


def _read_env_args(data: h5py.Group, path: Path) -> dict[str, Any]:
    raw = data.attrs.get("env_args")
    if raw is None:
        return {}
    return check_env_args(path, parse_json(raw, f"{path}: data attribute env_args"))


def _read_file(file: h5py.File, path: Path, filter_key: str | None, images: bool, budget: Budget):
    if not isinstance(file.get("data"), h5py.Group):
        raise ValueError(f"{path} has no 'data' group; not a robomimic-layout dataset")
    data = file["data"]
    env_args = _read_env_args(data, path)
    names = _demo_names(data)
    if filter_key is not None:
        if f"mask/{filter_key}" not in file:
            known = sorted(file["mask"]) if isinstance(file.get("mask"), h5py.Group) else []
            raise ValueError(f"{path} has no filter key {filter_key!r}; known: {known}")
        mask = _read_array(file[f"mask/{filter_key}"], path, f"mask/{filter_key}", budget, strings=True)
        wanted = {n.decode(errors="replace") if isinstance(n, bytes) else str(n) for n in mask.reshape(-1)}
        names = [name for name in names if name in wanted]
    if not names:
        raise ValueError(f"{path} holds no complete demos under data/ (expected groups demo_0, demo_1, ...)")
    observations, actions, episodes = _read_demos(data, names, images, path, budget)
    stored_spaces = (data.attrs.get("observation_space"), data.attrs.get("action_space"))
    return observations, actions, episodes, env_args, stored_spaces


def _dataset_node(node: Any, name: str, strings: bool = False) -> h5py.Dataset:
    """`node`, checked to be a dataset of numbers (or strings) with one row per step."""
    if not isinstance(node, h5py.Dataset):
        raise ValueError(f"{name} is not a dataset (found {type(node).__name__})")
    kind = node.dtype.kind
    if kind not in ("SOU" if strings else "biuf") or node.dtype.names is not None:
        raise ValueError(f"{name} has dtype {node.dtype}; expected {'strings' if strings else 'numbers'}")
    if node.ndim == 0 and not strings:
        raise ValueError(f"{name} is a scalar; expected one row per step")
    return node


def _read_array(node: Any, path: Path, name: str, budget: Budget, strings: bool = False) -> np.ndarray:
    """A dataset's values, after checking it is one, stores what it declares and fits the memory budget."""
    node = _dataset_node(node, name, strings)
    compressed = node.id.get_create_plist().get_nfilters() > 0
    elsewhere = node.external or node.is_virtual  # its bytes live in other files (read only with allow_external)
    stored = None if elsewhere else node.id.get_storage_size()
    check_array_decl(path, name, node.shape, node.dtype, budget, stored_bytes=stored, compressed=compressed)
    return node[()]


def _attr(attrs: h5py.AttributeManager, key: str, kind: type, demo: str) -> Any:
    value = attrs.get(key)
    if value is None:
        return None
    if isinstance(value, bytes):
        value = value.decode(errors="replace")
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(())[()]
    if isinstance(value, np.generic):
        value = value.item()
    if not isinstance(value, (str, int, float, bool)) or (kind is int and isinstance(value, str) and not value.isdigit()):
        raise ValueError(f"{demo} attribute {key} must be a single {kind.__name__}, got {preview(value)}")
    return kind(value)


def is_image(dataset: h5py.Dataset | np.ndarray) -> bool:
    """Whether an obs/ entry holds images (uint8 (T, H, W, C)), as the writer chunks and compresses them."""
    return dataset.dtype == np.uint8 and dataset.ndim == 4


def _read_demos(data: h5py.Group, names: list[str], images: bool, path: Path, budget: Budget):
    obs_parts: dict[str, list[np.ndarray]] = {}
    action_parts: list[np.ndarray] = []
    episodes: list[EpisodeInfo] = []
    start = 0
    keys: list[str] | None = None
    for name in names:
        demo = data[name]
        if not isinstance(demo, h5py.Group) or not isinstance(demo.get("obs"), h5py.Group):
            raise ValueError(f"{name} is not a demo group with an obs/ group inside")
        actions = _read_array(demo.get("actions"), path, f"{name}/actions", budget)
        if actions.ndim == 1:
            actions = actions[:, None]
        if actions.ndim != 2:
            raise ValueError(f"{name}/actions has shape {actions.shape}; expected (T, action_dim)")
        check_finite(path, f"{name}/actions", actions)
        length = len(actions)
        demo_keys = sorted(demo["obs"].keys())
        if keys is None:
            keys = demo_keys
        elif demo_keys != keys:
            raise ValueError(f"{name} has obs keys {demo_keys}, but earlier demos have {keys}")
        for key in keys:
            node = demo["obs"].get(key)
            streamed = not images and isinstance(node, h5py.Dataset) and is_image(node)
            if streamed:  # left in the file: only its frame size matters here
                check_image_size(path, f"{name}/obs/{key}", *node.shape[1:3])
            values = node[:0] if streamed else _read_array(node, path, f"{name}/obs/{key}", budget)
            check_lengths(path, {f"{name}/obs/{key}": len(node) if streamed else len(values), f"{name}/actions": length})
            if key in obs_parts and values.shape[1:] != obs_parts[key][0].shape[1:]:
                raise ValueError(f"{name}/obs/{key} has shape {values.shape[1:]} per step, earlier demos {obs_parts[key][0].shape[1:]}")
            check_finite(path, f"{name}/obs/{key}", values)
            obs_parts.setdefault(key, []).append(values)
        if action_parts and actions.shape[1] != action_parts[0].shape[1]:
            raise ValueError(f"{name}/actions has {actions.shape[1]} dimensions, earlier demos {action_parts[0].shape[1]}")
        action_parts.append(actions)
        attrs = demo.attrs
        episodes.append(
            EpisodeInfo(
                name=name,
                start=start,
                length=length,
                seed=_attr(attrs, "seed", int, name),
                mode=_attr(attrs, "mode", str, name),
                success=_attr(attrs, "success", bool, name),
                source=_attr(attrs, "source", str, name),
            )
        )
        start += length
    observations = {key: np.concatenate(parts) for key, parts in obs_parts.items()}
    return observations, np.concatenate(action_parts), episodes


def _compact(spec: dict[str, Any]) -> dict[str, Any]:
    """Uniform Box bounds as scalars, so an image space's attribute is a line, not 67,500 numbers per bound
    (`space_from_json` broadcasts them back over the shape)."""
    if spec["type"] == "Box":
        low, high = np.asarray(spec["low"]), np.asarray(spec["high"])
        if low.size and (low == low.flat[0]).all() and (high == high.flat[0]).all():
            return {**spec, "low": low.flat[0].item(), "high": high.flat[0].item()}
    if spec["type"] == "Dict":
        return {**spec, "spaces": {key: _compact(sub) for key, sub in spec["spaces"].items()}}
    if spec["type"] == "Tuple":
        return {**spec, "spaces": [_compact(sub) for sub in spec["spaces"]]}
    return spec


def _stored_space(raw: str | bytes | None) -> spaces.Space | None:
    if raw is None:
        return None
    description = parse_json(raw, "stored space attribute")
    try:
        return space_from_json(description)  # `_compact`'s scalar bounds are broadcast over the shape
    except (TypeError, ValueError, RecursionError) as err:
        raise ValueError(f"stored space attribute is not a valid space description ({err}): {str(raw)[:200]}") from None


def _resolve_spaces(env_args, stored, observations, actions, use_env, trusted_modules: Collection[str] = ()):
    """Per space: stored in the file, else the env's (if registered or its module trusted, and importable),
    else inferred from the data. An untrusted `module:EnvId` is refused, not imported."""
    obs_space = _stored_space(stored[0])
    action_space = _stored_space(stored[1])
    if obs_space is not None and action_space is not None:
        return obs_space, action_space, "file"
    env_name = env_args.get("env_name")
    if use_env and env_name:
        try:
            env = make_env(env_name, env_args.get("env_kwargs"), trusted_modules=trusted_modules)
        except UnknownEnvError:
            env = None  # another tool's env that is not installed here: fall back to the data
        if env is not None:
            env.close()
            return obs_space or env.observation_space, action_space or env.action_space, "env"
    obs_space = obs_space or infer_observation_space(observations)
    return obs_space, action_space or infer_action_space(actions), "data"


def infer_observation_space(observations: Mapping[str, np.ndarray]) -> spaces.Space:
    """A Dict of Boxes: uint8 keys get [0, 255] (images), others the data's per-element min/max.

    A file whose only key is `ARRAY_OBS_KEY` holds a flat observation and gets that key's Box.
    """
    boxes = {}
    for key, values in observations.items():
        if values.dtype == np.uint8:
            boxes[key] = spaces.Box(0, 255, shape=values.shape[1:], dtype=np.uint8)
        else:
            dtype = values.dtype if np.issubdtype(values.dtype, np.floating) else np.float32
            boxes[key] = spaces.Box(values.min(axis=0).astype(dtype), values.max(axis=0).astype(dtype), dtype=dtype)
    if list(boxes) == [ARRAY_OBS_KEY]:
        return boxes[ARRAY_OBS_KEY]
    return spaces.Dict(boxes)


def infer_action_space(actions: np.ndarray) -> spaces.Space:
    """Non-negative integer actions -> MultiDiscrete(max + 1 per dim); float actions -> Box over the data's range.

    Integer actions with negative values are ambiguous (which categories exist?) and raise ValueError.
    """
    if np.issubdtype(actions.dtype, np.integer) or actions.dtype == np.bool_:
        if actions.min() < 0:
            raise ValueError(
                f"integer actions include {int(actions.min())}; cannot infer categories from negative values. "
                "Store an action_space attribute on the data group (see docs/dataset-format.md)"
            )
        return spaces.MultiDiscrete(actions.max(axis=0).astype(np.int64) + 1)
    if not np.issubdtype(actions.dtype, np.floating):
        raise ValueError(f"actions have dtype {actions.dtype}; expected integers or floats")
    return spaces.Box(actions.min(axis=0), actions.max(axis=0), dtype=actions.dtype)


def _cast_actions(actions: np.ndarray, action_space: spaces.Space, path: Path) -> np.ndarray:
    try:
        return _to_space_layout(actions, action_space)
    except ValueError as err:
        raise ValueError(f"{path}: actions do not fit the action space {action_space}: {err}") from None

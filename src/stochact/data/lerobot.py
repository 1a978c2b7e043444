"""LeRobot datasets (format v3.0) in a local folder: read for analyze/train/eval, written by `stochact export`.

LeRobot's documented layout (docs/dataset-format.md has the columns)::

    meta/info.json                        codebase_version "v3.0", fps, features {name: {dtype, shape, names}}
    meta/tasks.parquet                    task strings (the pandas index) -> task_index
    meta/episodes/chunk-*/file-*.parquet  one row per episode: length, dataset_from/to_index, where its data and
                                          video live (videos/<key>/from_timestamp: its first frame's time)
    meta/stats.json                       min/max/mean/std/count per feature (optional on read)
    data/chunk-*/file-*.parquet           one row per frame: the features, timestamp, frame_index,
                                          episode_index, index, task_index
    videos/<key>/chunk-*/file-*.mp4       the episodes' frames back to back

Observation features become stochact keys without their `observation.` / `observation.images.` prefix
(`observation.images.top` -> `top`); a dataset whose only observation is `observation.state` reads as a flat
array. stochact's own files also carry `info.json["stochact"]`: the env, the exact spaces and the
`state_layout` that splits `observation.state` and `observation.environment_state` back into the observations
they were concatenated from.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any, Collection

import numpy as np
from gymnasium import spaces

from stochact.data.checks import (
    MAX_VECTOR_SIZE,
    Budget,
    check_array_decl,
    check_env_args,
    check_finite,
    check_fps,
    check_image_size,
    check_path_template,
    check_space,
    check_type,
    inside,
    load_json,
)
from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import ARRAY_OBS_KEY, DatasetInfo, EpisodeInfo, _cast_actions, _compact, _resolve_spaces
from stochact.data.video import Mp4Writer, VideoConfig, _shrunk_size, decode_mp4, frames_at
from stochact.model.spaces import preview, space_to_json

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_FILE = "meta/episodes/chunk-000/file-000.parquet"
TASKS_FILE = "meta/tasks.parquet"
STATS_FILE = "meta/stats.json"
FRAME_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
"""Columns every v3.0 data file has besides the features (LeRobot's DEFAULT_FEATURES)."""
ACTION = "action"
STATE = "observation.state"
ENV_STATE = "observation.environment_state"
ENVIRONMENT_KEYS = ("object_state", "achieved_goal", "desired_goal")
"""Observation keys that describe the world rather than the robot: the export's default environment state
(the arm tasks' objects and targets from state; the Gymnasium-Robotics goals)."""
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
"""The quantiles LeRobot keeps per feature (its DEFAULT_QUANTILES), which its QUANTILES normalisation reads."""
IMAGES_PREFIX = "observation.images."


def is_lerobot_dataset(path: str | os.PathLike) -> bool:
    return (Path(path) / INFO_PATH).is_file()


def read_info(root: str | os.PathLike) -> dict[str, Any]:
    """meta/info.json, checked to be format v3.x with a positive finite fps, well-typed features and path
    templates that stay inside the dataset folder."""
    root = Path(root)
    path = root / INFO_PATH
    if not path.is_file():
        raise FileNotFoundError(f"{root} is not a LeRobot dataset: {INFO_PATH} is missing")
    info = check_type(path, "the document", load_json(path), dict)
    version = check_type(path, "codebase_version", info.get("codebase_version"), str)
    if not version.startswith("v3"):
        raise ValueError(
            f"{root} is LeRobot format {version}; stochact reads v3.0 (convert it with LeRobot's "
            "convert_dataset_v21_to_v30)"
        )
    check_fps(path, info.get("fps"))
    features = check_type(path, "features", info.get("features"), dict)
    for name, feature in features.items():
        check_type(path, f"feature {name!r}", feature, dict)
        check_type(path, f"feature {name!r} dtype", feature.get("dtype"), str)
        shape = check_type(path, f"feature {name!r} shape", feature.get("shape"), list)
        for size in shape:
            check_type(path, f"feature {name!r} shape", size, int)
        if len(shape) > 4 or any(not 0 < size <= MAX_VECTOR_SIZE for size in shape):
            raise ValueError(f"{path}: feature {name!r} has shape {preview(shape)}; expected 1 to 4 sizes of 1 to {MAX_VECTOR_SIZE}")
    if ACTION not in features:
        raise ValueError(f"{path} declares no '{ACTION}' feature; features are {sorted(features)}")
    for key, names in (("data_path", ("chunk_index", "file_index")), ("video_path", ("video_key", "chunk_index", "file_index"))):
        if info.get(key) is not None:
            check_path_template(path, key, info[key], names)
    return info


def observation_key(feature: str) -> str:
    """`observation.images.top` -> `top`, `observation.state` -> `state` (policy module names allow no dots)."""
    return feature.removeprefix(IMAGES_PREFIX).removeprefix("observation.").replace(".", "_")


# ----------------------------------------------------------------------------------------------- reader
def load_lerobot(
    path: str | os.PathLike,
    *,
    max_side: int | None = None,
    use_env: bool = True,
    trusted_modules: Collection[str] = (),
    memory_budget: int | Budget | None = None,
) -> tuple[Demonstrations, DatasetInfo]:
    """Every frame of a local LeRobot v3.0 dataset, episodes in episode_index order, as Demonstrations.

    Camera frames are decoded with PyAV; `max_side` shrinks them while decoding (see `decode_mp4`), which is
    how `stochact analyze` reads 640x480 video without holding it at full size. Spaces: the ones stochact
    stored, else the env's (when `use_env` and the stored env is registered or its module trusted, see
    `stochact.envs.trust`), else from the data (features' dtypes and shapes, the data's range as Box bounds).
    Every field is checked as `stochact.data.checks` describes; files outside the folder are never read.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(path)
    budget = Budget.of(memory_budget)
    info = read_info(root)
    where = root / INFO_PATH
    features, fps = info["features"], check_fps(where, info["fps"])
    observation_features = [name for name in features if name.startswith("observation.")]
    for name in [ACTION, *observation_features]:
        dtype = features[name]["dtype"]
        if dtype not in ("video", "image") and _numeric_dtype(dtype) is None:
            raise ValueError(f"{where}: feature {name!r} has dtype {preview(dtype)}; stochact reads numeric, image and video features")
    video_features = [name for name in observation_features if features[name]["dtype"] == "video"]
    if ACTION in video_features or features[ACTION]["dtype"] in ("video", "image"):
        raise ValueError(f"{where}: the '{ACTION}' feature must be numeric, got {features[ACTION]['dtype']}")
    table_features = [ACTION] + [name for name in observation_features if name not in video_features]
    files = [inside(root, str(file.relative_to(root)), "data file") for file in sorted((root / "data").glob("chunk-*/file-*.parquet"))]
    if not files:
        raise ValueError(f"{root} holds no data/chunk-*/file-*.parquet files")
    columns = table_features + ["episode_index", "frame_index", "timestamp"]
    try:
        for file in files:
            _check_parquet(file, budget)
        table = pa.concat_tables([pq.read_table(file, columns=columns) for file in files])
    except (pa.ArrowException, KeyError, OSError) as err:
        raise ValueError(f"{root}: cannot read its data files: {str(err).splitlines()[0]}") from None
    episode = _index_column(table, "episode_index", root)
    frame_index = _index_column(table, "frame_index", root)
    order = np.lexsort((frame_index, episode))
    episode, frame_index = episode[order], frame_index[order]
    timestamps = _feature_array(table, "timestamp", {"dtype": None, "shape": [1]}, root).reshape(-1)[order].astype(np.float64)
    indices, starts, lengths = np.unique(episode, return_index=True, return_counts=True)
    if (frame_index != np.arange(len(episode)) - np.repeat(starts, lengths)).any():
        raise ValueError(f"{root}: an episode's frame_index values are not 0, 1, 2, ... (repeated or missing frames)")
    actions = _feature_array(table, ACTION, features[ACTION], root)[order]
    stored = check_type(where, "stochact", info.get("stochact") or {}, dict)
    layout = _read_layout(where, stored.get("state_layout") or {}, features)
    observations: dict[str, np.ndarray] = {}
    for name in observation_features:
        if name in video_features:
            values = _video_frames(root, info, name, episode, timestamps, fps, max_side, budget)
        elif features[name]["dtype"] == "image":
            values = _embedded_images(table.column(name).to_pylist(), max_side, root, name, budget)[order]
        else:
            values = _feature_array(table, name, features[name], root)[order]
        if name in layout:  # a vector stochact concatenated: back to its observations
            edges = np.cumsum([size for _, size in layout[name]])[:-1]
            for (key, _), part in zip(layout[name], np.split(values, edges, axis=1)):
                if key in observations and not np.array_equal(observations[key], part):
                    raise ValueError(f"{root}: observation {preview(key)} is in two state features with different values")
                observations[key] = part
        else:
            observations[observation_key(name)] = values
    if not observations:
        raise ValueError(f"{root} declares no observation.* feature")
    laid_out = {key for parts in layout.values() for key, _ in parts}
    if len(observations) != len(laid_out) + sum(name not in layout for name in observation_features):
        raise ValueError(f"{root}: observation features {observation_features} collide once their prefixes are dropped")
    if list(observations) == ["state"] and observations["state"].ndim == 2:
        observations = {ARRAY_OBS_KEY: observations["state"]}  # a foreign state-only dataset reads as a flat array

    episodes = tuple(
        EpisodeInfo(name=f"episode_{int(i)}", start=int(s), length=int(n), seed=None, mode=None, success=None, source=None)
        for i, s, n in zip(indices, starts, lengths)
    )
    env_args = check_env_args(where, stored.get("env_args") or {})
    stored_spaces = tuple(json.dumps(stored[key]) if key in stored else None for key in ("observation_space", "action_space"))
    try:
        obs_space, action_space, spaces_from = _resolve_spaces(
            env_args, stored_spaces, observations, actions, use_env, trusted_modules
        )
    except ValueError as err:
        raise ValueError(f"{root}: {err}") from None
    check_space(where, "observation space", obs_space)
    check_space(where, "action space", action_space)
    if isinstance(obs_space, spaces.Dict) and set(obs_space.spaces) != set(observations):
        raise ValueError(f"{root}: observations {sorted(observations)} do not match the stored space's {sorted(obs_space.spaces)}")
    obs_space = _with_image_shapes(obs_space, observations)
    if layout and isinstance(obs_space, spaces.Dict):
        observations = {key: values.astype(obs_space[key].dtype, copy=False) for key, values in observations.items()}
    elif layout:
        observations = {key: values.astype(obs_space.dtype, copy=False) for key, values in observations.items()}
    flat = not isinstance(obs_space, spaces.Dict)
    if flat and list(observations) != [ARRAY_OBS_KEY]:
        raise ValueError(f"{root}: observations {sorted(observations)} do not match the stored space {obs_space}")
    demos = Demonstrations(observations[ARRAY_OBS_KEY] if flat else observations, _cast_actions(actions, action_space, root))
    return demos, DatasetInfo.from_env_args(root, env_args, obs_space, action_space, spaces_from, episodes)


def _read_layout(where: Path, layout: Any, features: dict[str, Any]) -> dict[str, list[tuple[str, int]]]:
    """info.json["stochact"]["state_layout"]: for each concatenated vector feature, its observations' keys and
    sizes in order, which must add up to the feature's length."""
    check_type(where, "stochact state_layout", layout, dict)
    checked = {}
    for name, parts in layout.items():
        if name not in (STATE, ENV_STATE) or name not in features:
            raise ValueError(f"{where}: stochact state_layout names {preview(name)}; expected a declared {STATE} or {ENV_STATE}")
        check_type(where, f"stochact state_layout {name}", parts, list)
        checked[name] = []
        for part in parts:
            if not (isinstance(part, list) and len(part) == 2 and isinstance(part[0], str) and part[0]
                    and isinstance(part[1], int) and not isinstance(part[1], bool) and part[1] > 0):
                raise ValueError(f"{where}: stochact state_layout {name} entry {preview(part)} is not [key, size > 0]")
            checked[name].append((part[0], part[1]))
        if [sum(size for _, size in checked[name])] != features[name]["shape"]:
            raise ValueError(f"{where}: stochact state_layout {name} adds up to {sum(s for _, s in checked[name])} "
                             f"elements; the feature has shape {preview(features[name]['shape'])}")
    return checked


def _numeric_dtype(name: str) -> np.dtype | None:
    """The numpy dtype a feature's dtype names, if it is a number or a bool (not a string or an object)."""
    try:
        dtype = np.dtype(name)
    except TypeError:
        return None
    return dtype if dtype.kind in "biuf" else None


def _check_parquet(file: Path, budget: Budget) -> None:
    """Charge a data file's uncompressed size to the budget, from its footer, before reading it."""
    import pyarrow.parquet as pq

    metadata = pq.ParquetFile(file).metadata
    declared = sum(metadata.row_group(i).total_byte_size for i in range(metadata.num_row_groups))
    check_array_decl(file, "row groups", (declared,), np.uint8, budget, stored_bytes=file.stat().st_size, compressed=True)


def _index_column(table, name: str, root: Path) -> np.ndarray:
    values = _feature_array(table, name, {"dtype": None, "shape": [1]}, root).reshape(-1)
    if values.dtype.kind not in "iu" or (values < 0).any():
        raise ValueError(f"{root}: column {name!r} must hold non-negative integers, got {values.dtype}")
    return values


def _feature_array(table, name: str, feature: dict[str, Any], root: Path) -> np.ndarray:
    """A (N, *shape) array of a numeric feature (scalars, fixed-size lists, or nested lists), in the dtype the
    column stores, which must be the one the feature declares (`None`: any number); floats must be finite."""
    import pyarrow as pa

    column = table.column(name).combine_chunks()
    while pa.types.is_list(column.type) or pa.types.is_large_list(column.type) or pa.types.is_fixed_size_list(column.type):
        column = column.flatten()
    if not (pa.types.is_integer(column.type) or pa.types.is_floating(column.type) or pa.types.is_boolean(column.type)):
        raise ValueError(f"{root}: column {name!r} holds {column.type}; expected numbers")
    if column.null_count:
        raise ValueError(f"{root}: column {name!r} holds {column.null_count} missing values")
    values = column.to_numpy(zero_copy_only=False)
    declared = feature["dtype"]
    if declared is not None and values.dtype != _numeric_dtype(declared):
        raise ValueError(f"{root}: feature {name!r} is declared {declared} but its column holds {values.dtype}")
    shape = tuple(feature["shape"])
    if values.size != len(table) * int(np.prod(shape)):
        raise ValueError(f"{root}: feature {name!r} holds {values.size} values for {len(table)} frames of shape {shape}")
    values = values.reshape(len(table), *shape)
    check_finite(root, f"feature {name!r}", values.reshape(len(table), -1))
    return values


def _video_frames(root: Path, info, name, episode, timestamps, fps: float, max_side: int | None, budget: Budget) -> np.ndarray:
    """Each frame's image: episode e's frame at time t is the video's frame at from_timestamp(e) + t."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = [f"videos/{name}/{field}" for field in ("chunk_index", "file_index", "from_timestamp")]
    episode_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not episode_files:
        raise ValueError(f"{root} holds no meta/episodes/chunk-*/file-*.parquet files")
    rows: dict[int, tuple[int, int, float]] = {}
    for file in episode_files:
        file = inside(root, str(file.relative_to(root)), "episodes file")
        try:
            _check_parquet(file, budget)
            table = pq.read_table(file, columns=["episode_index", *columns])
        except (pa.ArrowException, KeyError, OSError, ValueError) as err:
            raise ValueError(f"{file}: cannot read the {name} video columns: {str(err).splitlines()[0]}") from None
        chunk, file_index, index = (_index_column(table, column, file) for column in (columns[0], columns[1], "episode_index"))
        start = _feature_array(table, columns[2], {"dtype": None, "shape": [1]}, file).reshape(-1)
        for e, c, f, t in zip(index.tolist(), chunk.tolist(), file_index.tolist(), start.tolist()):
            rows[e] = (c, f, float(t))
    missing = sorted(set(np.unique(episode).tolist()) - set(rows))
    if missing:
        raise ValueError(f"{root}: meta/episodes lists no {name} video for episodes {missing[:5]}")
    wanted = timestamps + np.array([rows[int(e)][2] for e in episode])
    where = np.array([rows[int(e)][:2] for e in episode])
    video_path = info.get("video_path") or VIDEO_PATH
    frames = None
    for chunk, file_index in np.unique(where, axis=0):
        relative = video_path.format(video_key=name, chunk_index=int(chunk), file_index=int(file_index))
        path = inside(root, relative, f"video of {name}")
        decoded, times = decode_mp4(path, max_side, budget)
        selected = np.flatnonzero((where == (chunk, file_index)).all(axis=1))
        if frames is None:
            budget.take(root, f"{name} frames", len(episode) * decoded[0].nbytes)
            frames = np.empty((len(episode), *decoded.shape[1:]), dtype=np.uint8)
        elif decoded.shape[1:] != frames.shape[1:]:
            raise ValueError(f"{path} has frames of {decoded.shape[1:]}, other videos of {name} {frames.shape[1:]}")
        frames[selected] = frames_at(decoded, times, wanted[selected], 0.5 / fps, path)
    return frames


def _embedded_images(cells: list[Any], max_side: int | None, root: Path, name: str, budget: Budget) -> np.ndarray:
    """`image` features: PNG/JPEG bytes embedded in the parquet rows (LeRobot's datasets.Image); each image's
    size is read from its header and checked before it is decoded."""
    from PIL import Image, UnidentifiedImageError

    images = []
    for row, cell in enumerate(cells):
        if not isinstance(cell, dict) or not isinstance(cell.get("bytes"), bytes):
            raise ValueError(f"{root}: image feature {name!r} row {row} holds no image bytes")
        try:
            image = Image.open(io.BytesIO(cell["bytes"]))
            check_image_size(root, f"image feature {name!r} row {row}", image.height, image.width)
            height, width = _shrunk_size(image.height, image.width, max_side)
            budget.take(root, f"image feature {name!r} row {row}", height * width * 3)
            image = image.convert("RGB")
            if (height, width) != (image.height, image.width):
                image = image.resize((width, height), Image.BOX)
            images.append(np.asarray(image))
        except (UnidentifiedImageError, OSError, Image.DecompressionBombError) as err:
            raise ValueError(f"{root}: image feature {name!r} row {row} is not a readable image: {err}") from None
    if len({image.shape for image in images}) > 1:
        raise ValueError(f"{root}: image feature {name!r} holds images of different sizes")
    return np.stack(images)


def _with_image_shapes(space: spaces.Space, observations: dict[str, np.ndarray]) -> spaces.Space:
    """The observation space with each image's shape as decoded (smaller than stored when shrunk on read)."""
    if not isinstance(space, spaces.Dict):
        return space
    boxes = dict(space.spaces)
    for key, values in observations.items():
        if values.dtype == np.uint8 and values.ndim == 4 and boxes[key].shape != values.shape[1:]:
            boxes[key] = spaces.Box(0, 255, values.shape[1:], np.uint8)
    return spaces.Dict(boxes)


# ----------------------------------------------------------------------------------------------- writer
def state_layout(
    observations: dict[str, np.ndarray],
    environment_keys: Collection[str] | None = None,
    state_keys: Collection[str] | None = None,
) -> dict[str, list[str]]:
    """Which vector observations make up `observation.state` and which `observation.environment_state`.

    LeRobot's policies read the robot's own state as one `observation.state` vector and what the world is
    (objects, targets) as `observation.environment_state`; ACT and Diffusion Policy without a camera refuse to
    train on a robot state alone. The rule: the keys in `environment_keys` (default: those of
    `ENVIRONMENT_KEYS` the observation has) form the environment state, and the keys in `state_keys` (default:
    every other vector) the robot state, each in the observation's key order. A key may be in both: a car whose
    only observation is its line sensors gives LeRobot that vector as both. An empty group gets no feature.
    """
    vectors = [key for key, values in observations.items() if not _is_image(values)]
    for name, keys in (("environment state", environment_keys), ("robot state", state_keys)):
        unknown = sorted(set(keys or ()) - set(vectors))
        if unknown:
            raise ValueError(f"{name} keys {unknown} are not vector observations; the dataset's are {vectors}")
    if environment_keys is None:
        environment_keys = ENVIRONMENT_KEYS
    environment = [key for key in vectors if key in environment_keys]
    state = [key for key in vectors if key not in environment] if state_keys is None else [key for key in vectors if key in state_keys]
    groups = {STATE: state, ENV_STATE: environment}
    return {name: keys for name, keys in groups.items() if keys}


def export_lerobot(
    demos: Demonstrations,
    info: DatasetInfo,
    out: str | os.PathLike,
    *,
    fps: int,
    task: str = "",
    robot_type: str | None = None,
    environment_keys: Collection[str] | None = None,
    state_keys: Collection[str] | None = None,
    video: VideoConfig = VideoConfig(),
) -> Path:
    """Write `demos` as a LeRobot v3.0 dataset in the new folder `out`: one data file, one MP4 per camera,
    laid out as LeRobot's own recorder does, so that `lerobot-train` runs on it unchanged.

    Images (uint8 (H, W, 3) observations) become videos `observation.images.<key>`; the vector observations
    are concatenated into `observation.state` and `observation.environment_state` as `state_layout` splits
    them (a flat observation is the robot state), with a name per element. Vectors and actions are float32,
    as LeRobot's policies take them: exact for float32 and integer actions, float64 values rounded to float32.
    `info.json["stochact"]` keeps the exact spaces and the layout, so stochact reads the file back key by key
    in the source's dtypes. `task` is the language instruction every frame gets (LeRobot's task_index 0).
    Statistics are LeRobot's: per episode (in meta/episodes) and aggregated over episodes (meta/stats.json).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(out)
    if root.exists() and any(root.iterdir()):
        raise ValueError(f"export folder {root} exists and is not empty; choose a new folder")
    if fps < 1:
        raise ValueError(f"fps must be a positive integer, got {fps}")
    observations = demos.observations if isinstance(demos.observations, dict) else {ARRAY_OBS_KEY: demos.observations}
    for key, values in observations.items():
        if not _is_image(values) and values.ndim != 2:
            raise ValueError(f"observation {key!r} of shape {values.shape[1:]} is neither a vector nor an RGB image")
    layout = state_layout(observations, environment_keys, state_keys)
    columns: dict[str, np.ndarray] = {ACTION: np.asarray(demos.actions, dtype=np.float32)}
    columns.update({name: np.concatenate([observations[key] for key in keys], axis=1).astype(np.float32) for name, keys in layout.items()})
    videos = {IMAGES_PREFIX + key: values for key, values in observations.items() if _is_image(values)}
    if not info.episodes:
        raise ValueError("the dataset holds no episodes; there is nothing to export")
    lengths = np.array([episode.length for episode in info.episodes])
    starts = np.array([episode.start for episode in info.episodes])
    if lengths.sum() != len(demos) or (starts != np.concatenate([[0], np.cumsum(lengths)[:-1]])).any():
        raise ValueError("the dataset's episodes do not tile its samples in order")
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    frames = {
        "timestamp": (frame_index / fps).astype(np.float32),
        "frame_index": frame_index.astype(np.int64),
        "episode_index": np.repeat(np.arange(len(lengths)), lengths).astype(np.int64),
        "index": np.arange(len(demos), dtype=np.int64),
        "task_index": np.zeros(len(demos), dtype=np.int64),
    }
    names = {name: [_element_name(key, i, observations[key].shape[1]) for key in keys for i in range(observations[key].shape[1])]
             for name, keys in layout.items()}
    size = columns[ACTION].shape[1]
    features = {ACTION: _feature(columns[ACTION], [_element_name(ACTION, i, size) for i in range(size)])}
    features.update({name: _feature(columns[name], names[name]) for name in layout})
    features.update({name: _video_feature(values, fps, video) for name, values in videos.items()})
    features.update({name: {"dtype": str(values.dtype), "shape": [1], "names": None} for name, values in frames.items()})

    data = {name: _arrow_column(values) for name, values in {**columns, **frames}.items()}
    (root / "data/chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(data), root / DATA_PATH.format(chunk_index=0, file_index=0))
    episodes: dict[str, list] = {
        "episode_index": list(range(len(lengths))),
        "tasks": [[task]] * len(lengths),
        "length": lengths.tolist(),
        "data/chunk_index": [0] * len(lengths),
        "data/file_index": [0] * len(lengths),
        "dataset_from_index": starts.tolist(),
        "dataset_to_index": (starts + lengths).tolist(),
    }
    for name, values in videos.items():
        with Mp4Writer(root / VIDEO_PATH.format(video_key=name, chunk_index=0, file_index=0), fps, *values.shape[1:3], video) as writer:
            writer.write(values)
        episodes[f"videos/{name}/chunk_index"] = [0] * len(lengths)
        episodes[f"videos/{name}/file_index"] = [0] * len(lengths)
        episodes[f"videos/{name}/from_timestamp"] = (starts / fps).tolist()
        episodes[f"videos/{name}/to_timestamp"] = ((starts + lengths) / fps).tolist()
    per_episode = [
        {**{name: _vector_stats(values[s:s + n]) for name, values in {**columns, **frames}.items()},
         **{name: _image_stats(values[s:s + n]) for name, values in videos.items()}}
        for s, n in zip(starts, lengths)
    ]
    for name in per_episode[0]:
        for stat in per_episode[0][name]:
            episodes[f"stats/{name}/{stat}"] = [episode[name][stat].tolist() for episode in per_episode]
    episodes["meta/episodes/chunk_index"] = [0] * len(lengths)
    episodes["meta/episodes/file_index"] = [0] * len(lengths)
    (root / EPISODES_FILE).parent.mkdir(parents=True)
    pq.write_table(pa.table(episodes), root / EPISODES_FILE)
    _write_tasks(root / TASKS_FILE, [task])
    stats = {name: {stat: value.tolist() for stat, value in _aggregate([e[name] for e in per_episode]).items()} for name in per_episode[0]}
    (root / STATS_FILE).write_text(json.dumps(stats, indent=2) + "\n")

    info_json = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(lengths),
        "total_frames": len(demos),
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if videos else None,
        "features": features,
        "stochact": {
            "env_args": info.env_args,
            "observation_space": _compact(space_to_json(info.observation_space)),
            "action_space": _compact(space_to_json(info.action_space)),
            "state_layout": {name: [[key, observations[key].shape[1]] for key in keys] for name, keys in layout.items()},
        },
    }
    (root / INFO_PATH).write_text(json.dumps(info_json, indent=4) + "\n")
    return root


def _is_image(values: np.ndarray) -> bool:
    return values.dtype == np.uint8 and values.ndim == 4 and values.shape[-1] == 3


def _element_name(key: str, index: int, size: int) -> str:
    """`ee_pos.0`, `ee_pos.1`, ...; a one-element observation keeps its own name (`gripper`)."""
    return key if size == 1 else f"{key}.{index}"


def _feature(values: np.ndarray, names: list[str]) -> dict[str, Any]:
    return {"dtype": str(values.dtype), "shape": list(values.shape[1:]), "names": names}


def _video_feature(frames: np.ndarray, fps: int, video: VideoConfig) -> dict[str, Any]:
    height, width = frames.shape[1:3]
    return {
        "dtype": "video",
        "shape": [height, width, 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": height,
            "video.width": width,
            "video.codec": video.codec,
            "video.pix_fmt": video.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": fps,
            "video.channels": 3,
            "has_audio": False,
        },
    }


def _arrow_column(values: np.ndarray):
    """Shape (1,) features are plain values, longer vectors fixed-size lists (as LeRobot's datasets.Features)."""
    import pyarrow as pa

    if values.ndim == 1 or values.shape[1] == 1:
        return pa.array(values.reshape(-1))
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def _write_tasks(path: Path, tasks: list[str]) -> None:
    """LeRobot reads tasks with pandas: the task strings are the frame's index, task_index its column."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "__index_level_0__": pa.array(tasks)})
    pandas_metadata = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    pq.write_table(table.replace_schema_metadata({"pandas": json.dumps(pandas_metadata)}), path)


def _vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """One episode's statistics of a (T, D) feature, per element, as LeRobot's compute_episode_stats keeps
    them: min, max, mean, std, count and the QUANTILES (exact here, where LeRobot estimates them from a
    5000-bin histogram, so the two agree to a bin)."""
    values = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    return {
        "min": values.min(axis=0),
        "max": values.max(axis=0),
        "mean": values.mean(axis=0),
        "std": values.std(axis=0),
        "count": np.array([len(values)]),
        **{name: np.quantile(values, q, axis=0, method="inverted_cdf") for name, q in QUANTILES.items()},
    }


def _image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """One episode's per-channel statistics of a camera, in [0, 1] and shaped (3, 1, 1), over the frames
    LeRobot samples (about T**0.75 of them, at least 100, evenly spaced) and its pixels (every one, or every
    k-th row and column of an image whose side is 300 px or more, as LeRobot's auto_downsample_height_width)."""
    length = len(frames)
    count = min(length, max(100, min(int(length**0.75), 10_000)))
    sampled = frames[np.round(np.linspace(0, length - 1, count)).astype(int)]
    height, width = sampled.shape[1:3]
    if max(height, width) >= 300:
        stride = int(max(height, width) / 150)
        sampled = sampled[:, ::stride, ::stride]
    # exact quantiles of uint8 pixels from their counts, far cheaper than sorting them
    histograms = np.stack([np.bincount(sampled[..., c].reshape(-1), minlength=256) for c in range(3)])  # (3, 256)
    cumulative = histograms.cumsum(axis=1)
    pixels = cumulative[:, -1]
    levels = np.arange(256, dtype=np.float64)
    mean = (histograms * levels).sum(axis=1) / pixels
    std = np.sqrt((histograms * (levels - mean[:, None]) ** 2).sum(axis=1) / pixels)
    stats = {
        "min": (histograms > 0).argmax(axis=1).astype(np.float64),
        "max": 255.0 - (histograms[:, ::-1] > 0).argmax(axis=1),
        "mean": mean,
        "std": std,
        **{name: (cumulative < q * pixels[:, None]).sum(axis=1).astype(np.float64) for name, q in QUANTILES.items()},
    }
    return {**{name: (value / 255.0).reshape(3, 1, 1) for name, value in stats.items()}, "count": np.array([count])}


def _aggregate(per_episode: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The dataset's statistics from its episodes', as LeRobot's aggregate_feature_stats: min of mins, max of
    maxes, count-weighted means, the pooled variance, count-weighted quantiles."""
    counts = np.stack([stats["count"] for stats in per_episode]).astype(np.float64)  # (E, 1)
    means = np.stack([stats["mean"] for stats in per_episode])
    weights = counts.reshape(-1, *[1] * (means.ndim - 1)) / counts.sum()
    mean = (means * weights).sum(axis=0)
    variance = ((np.stack([stats["std"] for stats in per_episode]) ** 2 + (means - mean) ** 2) * weights).sum(axis=0)
    return {
        "min": np.min([stats["min"] for stats in per_episode], axis=0),
        "max": np.max([stats["max"] for stats in per_episode], axis=0),
        "mean": mean,
        "std": np.sqrt(variance),
        "count": counts.sum(axis=0).astype(np.int64),
        **{name: (np.stack([stats[name] for stats in per_episode]) * weights).sum(axis=0) for name in QUANTILES},
    }

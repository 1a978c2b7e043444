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
array. stochact's own files also carry `info.json["stochact"]`: the env and the exact spaces.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import ARRAY_OBS_KEY, DatasetInfo, EpisodeInfo, _cast_actions, _compact, _resolve_spaces
from stochact.data.video import Mp4Writer, VideoConfig, _shrunk_size, decode_mp4, frames_at
from stochact.spaces import space_to_json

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
IMAGES_PREFIX = "observation.images."


def is_lerobot_dataset(path: str | os.PathLike) -> bool:
    return (Path(path) / INFO_PATH).is_file()


def read_info(root: str | os.PathLike) -> dict[str, Any]:
    """meta/info.json, checked to be format v3.x."""
    root = Path(root)
    path = root / INFO_PATH
    if not path.is_file():
        raise FileNotFoundError(f"{root} is not a LeRobot dataset: {INFO_PATH} is missing")
    try:
        info = json.loads(path.read_text())
        version, features = str(info["codebase_version"]), info["features"]
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise ValueError(f"{path} is damaged: {err}") from None
    if not version.startswith("v3"):
        raise ValueError(
            f"{root} is LeRobot format {version}; stochact reads v3.0 (convert it with LeRobot's "
            "convert_dataset_v21_to_v30)"
        )
    if ACTION not in features:
        raise ValueError(f"{path} declares no '{ACTION}' feature; features are {sorted(features)}")
    return info


def observation_key(feature: str) -> str:
    """`observation.images.top` -> `top`, `observation.state` -> `state` (policy module names allow no dots)."""
    return feature.removeprefix(IMAGES_PREFIX).removeprefix("observation.").replace(".", "_")


# ----------------------------------------------------------------------------------------------- reader
def load_lerobot(
    path: str | os.PathLike, *, max_side: int | None = None, use_env: bool = True
) -> tuple[Demonstrations, DatasetInfo]:
    """Every frame of a local LeRobot v3.0 dataset, episodes in episode_index order, as Demonstrations.

    Camera frames are decoded with PyAV; `max_side` shrinks them while decoding (see `decode_mp4`), which is
    how `stochact analyze` reads 640x480 video without holding it at full size. Spaces: the ones stochact
    stored, else the env's (when `use_env` and the stored env is importable), else from the data (features'
    dtypes and shapes, the data's range as Box bounds).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(path)
    info = read_info(root)
    features, fps = info["features"], int(info["fps"])
    observation_features = [name for name in features if name.startswith("observation.")]
    video_features = [name for name in observation_features if features[name]["dtype"] == "video"]
    table_features = [ACTION] + [name for name in observation_features if name not in video_features]
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise ValueError(f"{root} holds no data/chunk-*/file-*.parquet files")
    try:
        table = pa.concat_tables(
            [pq.read_table(file, columns=table_features + ["episode_index", "frame_index", "timestamp"]) for file in files]
        )
    except (pa.ArrowInvalid, KeyError, OSError) as err:
        raise ValueError(f"{root}: cannot read its data files: {str(err).splitlines()[0]}") from None
    episode = table.column("episode_index").to_numpy()
    order = np.lexsort((table.column("frame_index").to_numpy(), episode))
    episode, timestamps = episode[order], table.column("timestamp").to_numpy()[order].astype(np.float64)
    actions = _feature_array(table, ACTION, features[ACTION])[order]
    observations: dict[str, np.ndarray] = {}
    for name in observation_features:
        if name in video_features:
            values = _video_frames(root, info, name, episode, timestamps, fps, max_side)
        elif features[name]["dtype"] == "image":
            values = _embedded_images(table.column(name).to_pylist(), max_side)[order]
        else:
            values = _feature_array(table, name, features[name])[order]
        observations[observation_key(name)] = values
    if not observations:
        raise ValueError(f"{root} declares no observation.* feature")
    if len(observations) != len(observation_features):
        raise ValueError(f"{root}: observation features {observation_features} collide once their prefixes are dropped")
    if list(observations) == ["state"] and observations["state"].ndim == 2:
        observations = {ARRAY_OBS_KEY: observations["state"]}  # a state-only dataset reads as a flat array

    indices, starts, lengths = np.unique(episode, return_index=True, return_counts=True)
    episodes = tuple(
        EpisodeInfo(name=f"episode_{int(i)}", start=int(s), length=int(n), seed=None, mode=None, success=None, source=None)
        for i, s, n in zip(indices, starts, lengths)
    )
    stored = info.get("stochact") or {}
    env_args = stored.get("env_args") or {}
    stored_spaces = tuple(json.dumps(stored[key]) if key in stored else None for key in ("observation_space", "action_space"))
    try:
        obs_space, action_space, spaces_from = _resolve_spaces(env_args, stored_spaces, observations, actions, use_env)
    except ValueError as err:
        raise ValueError(f"{root}: {err}") from None
    if isinstance(obs_space, spaces.Dict) and set(obs_space.spaces) != set(observations):
        raise ValueError(f"{root}: observations {sorted(observations)} do not match the stored space's {sorted(obs_space.spaces)}")
    obs_space = _with_image_shapes(obs_space, observations)
    flat = not isinstance(obs_space, spaces.Dict)
    demos = Demonstrations(observations[ARRAY_OBS_KEY] if flat else observations, _cast_actions(actions, action_space, root))
    return demos, DatasetInfo.from_env_args(root, env_args, obs_space, action_space, spaces_from, episodes)


def _feature_array(table, name: str, feature: dict[str, Any]) -> np.ndarray:
    """A (N, *shape) array of a numeric feature (scalars, fixed-size lists, or nested lists)."""
    import pyarrow as pa

    column = table.column(name).combine_chunks()
    while pa.types.is_list(column.type) or pa.types.is_large_list(column.type) or pa.types.is_fixed_size_list(column.type):
        column = column.flatten()
    values = column.to_numpy(zero_copy_only=False)
    shape = tuple(feature["shape"])
    if values.size != len(table) * int(np.prod(shape)):
        raise ValueError(f"feature {name!r} holds {values.size} values for {len(table)} frames of shape {shape}")
    return values.reshape(len(table), *shape).astype(feature["dtype"], copy=False)


def _video_frames(root: Path, info, name, episode, timestamps, fps: int, max_side: int | None) -> np.ndarray:
    """Each frame's image: episode e's frame at time t is the video's frame at from_timestamp(e) + t."""
    import pyarrow.parquet as pq

    columns = [f"videos/{name}/{field}" for field in ("chunk_index", "file_index", "from_timestamp")]
    episode_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not episode_files:
        raise ValueError(f"{root} holds no meta/episodes/chunk-*/file-*.parquet files")
    rows: dict[int, tuple[int, int, float]] = {}
    for file in episode_files:
        try:
            part = pq.read_table(file, columns=["episode_index", *columns]).to_pydict()
        except (KeyError, OSError, ValueError) as err:
            raise ValueError(f"{file}: cannot read the {name} video columns: {str(err).splitlines()[0]}") from None
        for index, chunk, file_index, start in zip(part["episode_index"], *(part[c] for c in columns)):
            rows[int(index)] = (int(chunk), int(file_index), float(start))
    missing = sorted(set(np.unique(episode).tolist()) - set(rows))
    if missing:
        raise ValueError(f"{root}: meta/episodes lists no {name} video for episodes {missing[:5]}")
    wanted = timestamps + np.array([rows[int(e)][2] for e in episode])
    where = np.array([rows[int(e)][:2] for e in episode])
    video_path = info.get("video_path") or VIDEO_PATH
    frames = None
    for chunk, file_index in np.unique(where, axis=0):
        path = root / video_path.format(video_key=name, chunk_index=chunk, file_index=file_index)
        decoded, times = decode_mp4(path, max_side)
        selected = np.flatnonzero((where == (chunk, file_index)).all(axis=1))
        if frames is None:
            frames = np.empty((len(episode), *decoded.shape[1:]), dtype=np.uint8)
        frames[selected] = frames_at(decoded, times, wanted[selected], 0.5 / fps, path)
    return frames


def _embedded_images(cells: list[dict[str, Any]], max_side: int | None) -> np.ndarray:
    """`image` features: PNG/JPEG bytes embedded in the parquet rows (LeRobot's datasets.Image)."""
    from PIL import Image

    images = []
    for cell in cells:
        image = Image.open(io.BytesIO(cell["bytes"])).convert("RGB")
        height, width = _shrunk_size(image.height, image.width, max_side)
        if (height, width) != (image.height, image.width):
            image = image.resize((width, height), Image.BOX)
        images.append(np.asarray(image))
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
def export_lerobot(
    demos: Demonstrations,
    info: DatasetInfo,
    out: str | os.PathLike,
    *,
    fps: int,
    task: str = "",
    robot_type: str | None = None,
    video: VideoConfig = VideoConfig(),
) -> Path:
    """Write `demos` as a LeRobot v3.0 dataset in the new folder `out`: one data file, one MP4 per camera.

    Images (uint8 (H, W, 3) observations) become videos `observation.images.<key>`, other observations
    `observation.<key>` (a flat observation `observation.state`), with their dtypes, so actions read back
    bit-exact. `task` is the language instruction every frame gets (LeRobot's task_index 0).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(out)
    if root.exists() and any(root.iterdir()):
        raise ValueError(f"export folder {root} exists and is not empty; choose a new folder")
    if fps < 1:
        raise ValueError(f"fps must be a positive integer, got {fps}")
    observations = demos.observations if isinstance(demos.observations, dict) else {ARRAY_OBS_KEY: demos.observations}
    columns: dict[str, np.ndarray] = {ACTION: np.asarray(demos.actions)}
    videos: dict[str, np.ndarray] = {}
    for key, values in observations.items():
        if values.dtype == np.uint8 and values.ndim == 4 and values.shape[-1] == 3:
            videos[IMAGES_PREFIX + key] = values
        elif values.ndim == 2:
            columns[STATE if key == ARRAY_OBS_KEY else f"observation.{key}"] = values
        else:
            raise ValueError(f"observation {key!r} of shape {values.shape[1:]} is neither a vector nor an RGB image")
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
    features = {name: _feature(values) for name, values in columns.items()}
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
    episodes["meta/episodes/chunk_index"] = [0] * len(lengths)
    episodes["meta/episodes/file_index"] = [0] * len(lengths)
    (root / EPISODES_FILE).parent.mkdir(parents=True)
    pq.write_table(pa.table(episodes), root / EPISODES_FILE)
    _write_tasks(root / TASKS_FILE, [task])
    stats = {name: _stats(values) for name, values in {**columns, **frames}.items()}
    stats.update({name: _image_stats(values) for name, values in videos.items()})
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
        },
    }
    (root / INFO_PATH).write_text(json.dumps(info_json, indent=4) + "\n")
    return root


def _feature(values: np.ndarray) -> dict[str, Any]:
    return {"dtype": str(values.dtype), "shape": list(values.shape[1:]), "names": None}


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


def _stats(values: np.ndarray) -> dict[str, list]:
    values = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    return {
        "min": values.min(axis=0).tolist(),
        "max": values.max(axis=0).tolist(),
        "mean": values.mean(axis=0).tolist(),
        "std": values.std(axis=0).tolist(),
        "count": [len(values)],
    }


def _image_stats(frames: np.ndarray) -> dict[str, list]:
    """Per-channel statistics in [0, 1], shaped (3, 1, 1) as LeRobot keeps them for cameras."""
    pixels = frames.reshape(-1, 3)[:: max(1, frames[0].size // 3 // 4096)]  # a strided sample of each frame's pixels
    stats = _stats(pixels / 255.0)
    return {**{key: [[[v]] for v in value] for key, value in stats.items() if key != "count"}, "count": [len(frames)]}

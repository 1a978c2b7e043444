"""LeRobot v3.0 folders: a foreign dataset written to LeRobot's layout with pyarrow and PyAV, the export round
trip (bit-exact actions, frames >= 40 dB), shrinking on decode, and bad folders."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from gymnasium import spaces

from stochact.data.demonstrations import Demonstrations
from stochact.data.formats import dataset_format, load_dataset
from stochact.data.hdf5 import DatasetInfo, EpisodeInfo
from stochact.data.lerobot import FRAME_COLUMNS, _aggregate, _image_stats, _vector_stats, export_lerobot, load_lerobot, state_layout
from stochact.data.video import Mp4Writer, psnr

FPS = 10
HEIGHT, WIDTH = 32, 48


def _frame(episode: int, step: int) -> np.ndarray:
    """A smooth picture (a soft blob on a gradient, like a rendered scene) whose blob position says which
    (episode, step) it is."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    blob = np.exp(-((x - 8 - 3 * step) ** 2 + (y - 8 - 4 * episode) ** 2) / 18.0)[..., None]
    background = np.stack([x * 4, y * 6, np.full_like(x, 60 * episode)], axis=-1)
    return (background * (1 - blob) + np.array([230, 200, 40]) * blob).clip(0, 255).astype(np.uint8)


def _write_foreign(root, lengths=(5, 3, 4), files=((0, 1), (2,))):
    """A dataset as LeRobot's recorder lays it out: episodes spread over two data files and two video files,
    each video starting its episodes at their own from_timestamp; no stochact metadata."""
    rng = np.random.default_rng(0)
    features = {
        "action": {"dtype": "float32", "shape": [2], "names": ["shoulder", "gripper"]},
        "observation.state": {"dtype": "float32", "shape": [3], "names": None},
        "observation.images.top": {"dtype": "video", "shape": [HEIGHT, WIDTH, 3], "names": ["height", "width", "channels"]},
        **{name: {"dtype": "float32" if name == "timestamp" else "int64", "shape": [1], "names": None}
           for name in ("timestamp", "frame_index", "episode_index", "index", "task_index")},
    }
    (root / "meta").mkdir(parents=True)
    (root / "meta/info.json").write_text(json.dumps({
        "codebase_version": "v3.0", "fps": FPS, "features": features, "robot_type": "so100",
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
    }))
    truth = {"action": [], "state": [], "top": []}
    episodes = {key: [] for key in ("episode_index", "length", "videos/observation.images.top/chunk_index",
                                    "videos/observation.images.top/file_index", "videos/observation.images.top/from_timestamp")}
    index = 0
    for file_index, members in enumerate(files):
        rows = {key: [] for key in ("action", "observation.state", "timestamp", "frame_index", "episode_index", "index", "task_index")}
        path = root / f"videos/observation.images.top/chunk-000/file-{file_index:03d}.mp4"
        with Mp4Writer(path, FPS, HEIGHT, WIDTH) as video:
            for episode in members:
                episodes["episode_index"].append(episode)
                episodes["length"].append(lengths[episode])
                episodes["videos/observation.images.top/chunk_index"].append(0)
                episodes["videos/observation.images.top/file_index"].append(file_index)
                episodes["videos/observation.images.top/from_timestamp"].append(video.frames / FPS)
                for step in range(lengths[episode]):
                    action, state = rng.normal(size=2).astype(np.float32), rng.normal(size=3).astype(np.float32)
                    frame = _frame(episode, step)
                    video.write([frame])
                    for key, value in (("action", action), ("state", state), ("top", frame)):
                        truth[key].append(value)
                    for key, value in (("action", action.tolist()), ("observation.state", state.tolist()),
                                       ("timestamp", step / FPS), ("frame_index", step), ("episode_index", episode),
                                       ("index", index), ("task_index", 0)):
                        rows[key].append(value)
                    index += 1
        data = root / f"data/chunk-000/file-{file_index:03d}.parquet"
        data.parent.mkdir(parents=True, exist_ok=True)
        schema = pa.schema([("action", pa.list_(pa.float32())), ("observation.state", pa.list_(pa.float32(), 3)),
                            ("timestamp", pa.float32()), *((k, pa.int64()) for k in list(rows)[3:])])
        pq.write_table(pa.table(rows, schema=schema), data)
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(episodes), root / "meta/episodes/chunk-000/file-000.parquet")
    return {key: np.stack(value) for key, value in truth.items()}


def test_reads_a_foreign_dataset_frame_by_frame(tmp_path):
    truth = _write_foreign(tmp_path / "so100")
    assert dataset_format(tmp_path / "so100") == "lerobot"
    demos, info = load_dataset(tmp_path / "so100")
    assert [(e.start, e.length) for e in info.episodes] == [(0, 5), (5, 3), (8, 4)]
    np.testing.assert_array_equal(demos.actions, truth["action"])
    np.testing.assert_array_equal(demos.observations["state"], truth["state"])
    decoded = demos.observations["top"].astype(np.float64)
    distances = ((decoded[:, None] - truth["top"][None].astype(np.float64)) ** 2).mean(axis=(2, 3, 4))
    np.testing.assert_array_equal(distances.argmin(axis=1), np.arange(len(decoded)))  # each frame is its own
    assert psnr(truth["top"], demos.observations["top"]) >= 40
    assert info.env_name is None and info.spaces_from == "data"
    assert info.action_space.dtype == np.float32 and info.action_space.shape == (2,)
    assert info.observation_space["top"] == spaces.Box(0, 255, (HEIGHT, WIDTH, 3), np.uint8)


def test_shrinking_on_decode_changes_the_frames_and_the_space(tmp_path):
    _write_foreign(tmp_path / "so100")
    demos, info = load_lerobot(tmp_path / "so100", max_side=24)
    assert demos.observations["top"].shape == (12, 16, 24, 3)
    assert info.observation_space["top"].shape == (16, 24, 3)


def _demos(rng, lengths=(6, 4, 5)):
    n = sum(lengths)
    frames = np.stack([_frame(e, s) for e, length in enumerate(lengths) for s in range(length)])
    observations = {"image": frames, "ee_pos": rng.normal(size=(n, 3)).astype(np.float32),
                    "gripper": rng.integers(0, 2, (n, 1)).astype(np.float32)}
    actions = rng.integers(0, [3, 3, 3, 2], size=(n, 4))
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    obs_space = spaces.Dict({"image": spaces.Box(0, 255, (HEIGHT, WIDTH, 3), np.uint8),
                             "ee_pos": spaces.Box(-5, 5, (3,), np.float32), "gripper": spaces.Box(0, 1, (1,), np.float32)})
    info = DatasetInfo(
        path=None, env_name="stochact/PushPen-v0", env_kwargs={"obs_mode": "image"}, env_type=2,
        observation_space=obs_space, action_space=spaces.MultiDiscrete([3, 3, 3, 2]), spaces_from="file",
        episodes=tuple(EpisodeInfo(f"demo_{i}", int(s), n, i, None, True, "scripted") for i, (s, n) in enumerate(zip(starts, lengths))),
    )
    return Demonstrations(observations, actions), info


def test_export_round_trip_is_bit_exact_for_actions_and_above_40_db_for_frames(tmp_path):
    demos, info = _demos(np.random.default_rng(1))
    root = export_lerobot(demos, info, tmp_path / "out", fps=5, task="push the pen")
    back, back_info = load_lerobot(root, use_env=False)
    assert back.actions.dtype == demos.actions.dtype and np.array_equal(back.actions, demos.actions)
    for key in ("ee_pos", "gripper"):
        np.testing.assert_array_equal(back.observations[key], demos.observations[key])
    assert psnr(demos.observations["image"], back.observations["image"]) >= 40
    assert [(e.start, e.length) for e in back_info.episodes] == [(e.start, e.length) for e in info.episodes]
    assert back_info.env_args == info.env_args and back_info.spaces_from == "file"
    assert back_info.action_space == info.action_space

    # The files LeRobot's loader reads: features with shapes, per-episode rows, a pandas-indexed task table.
    meta = json.loads((root / "meta/info.json").read_text())
    assert meta["codebase_version"] == "v3.0" and meta["total_frames"] == len(demos) and meta["fps"] == 5
    assert meta["features"]["observation.images.image"]["dtype"] == "video"
    # LeRobot's policies read one float32 robot-state vector, with a name per element, and float32 actions.
    assert meta["features"]["observation.state"] == {"dtype": "float32", "shape": [4], "names": ["ee_pos.0", "ee_pos.1", "ee_pos.2", "gripper"]}
    assert meta["features"]["action"] == {"dtype": "float32", "shape": [4], "names": ["action.0", "action.1", "action.2", "action.3"]}
    assert "observation.environment_state" not in meta["features"]
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert set(data.column_names) == {"action", "observation.state", "timestamp", "frame_index", "episode_index", "index", "task_index"}
    np.testing.assert_array_equal(np.array(data.column("observation.state").to_pylist()),
                                  np.concatenate([demos.observations["ee_pos"], demos.observations["gripper"]], axis=1))
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert episodes["dataset_to_index"] == [6, 10, 15] and episodes["videos/observation.images.image/from_timestamp"] == [0.0, 1.2, 2.0]
    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    assert tasks.column("__index_level_0__").to_pylist() == ["push the pen"]
    stats = json.loads((root / "meta/stats.json").read_text())
    assert set(stats["action"]) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    assert set(stats) == {"action", "observation.state", "observation.images.image", *FRAME_COLUMNS}
    assert np.shape(stats["observation.images.image"]["mean"]) == (3, 1, 1)
    assert episodes["stats/action/count"] == [[6], [4], [5]]


def test_stats_are_lerobots_per_episode_statistics_aggregated():
    """LeRobot's compute_episode_stats / aggregate_stats, written out for a small case: the pooled std of two
    episodes, count-weighted quantiles, and image statistics per channel in [0, 1]."""
    first, second = np.array([[0.0], [2.0]]), np.array([[4.0], [4.0], [10.0]])
    stats = _aggregate([_vector_stats(first), _vector_stats(second)])
    np.testing.assert_allclose(stats["mean"], [4.0])
    np.testing.assert_allclose(stats["std"], np.std([0, 2, 4, 4, 10]))
    assert stats["count"].tolist() == [5] and stats["min"].tolist() == [0.0] and stats["max"].tolist() == [10.0]
    np.testing.assert_allclose(stats["q50"], (2 * 0.0 + 3 * 4.0) / 5)  # each episode's median, weighted by its length
    frames = np.zeros((4, 2, 2, 3), np.uint8)
    frames[..., 0], frames[:2, :, :, 2] = 255, 51
    image = _image_stats(frames)
    assert image["mean"].shape == (3, 1, 1) and image["count"].tolist() == [4]
    np.testing.assert_allclose(image["mean"].reshape(3), [1.0, 0.0, 0.1])
    np.testing.assert_allclose(image["std"].reshape(3), [0.0, 0.0, 0.1])
    np.testing.assert_allclose(image["q99"].reshape(3), [1.0, 0.0, 0.2])
    np.testing.assert_allclose(image["q10"].reshape(3), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(image["min"].reshape(3), [1.0, 0.0, 0.0])


def test_state_layout_splits_robot_from_environment_state(tmp_path):
    rng = np.random.default_rng(4)
    n = 6
    observations = {"ee_pos": rng.normal(size=(n, 3)).astype(np.float32), "gripper": np.ones((n, 1), np.float32),
                    "object_state": rng.normal(size=(n, 5)).astype(np.float32)}
    assert state_layout(observations) == {"observation.state": ["ee_pos", "gripper"], "observation.environment_state": ["object_state"]}
    assert state_layout(observations, ()) == {"observation.state": ["ee_pos", "gripper", "object_state"]}
    assert state_layout(observations, ["gripper", "object_state"]) == {
        "observation.state": ["ee_pos"], "observation.environment_state": ["gripper", "object_state"]}
    with pytest.raises(ValueError, match=r"\['ball'\] are not vector observations.*ee_pos"):
        state_layout(observations, ["ball"])

    obs_space = spaces.Dict({key: spaces.Box(-9, 9, values.shape[1:], np.float32) for key, values in observations.items()})
    info = DatasetInfo(None, "stochact/Reach-v0", {"obs_mode": "state"}, 2, obs_space, spaces.MultiDiscrete([3, 3, 3, 2]),
                       "file", (EpisodeInfo("demo_0", 0, n, 0, None, True, "scripted"),))
    demos = Demonstrations(observations, rng.integers(0, 2, size=(n, 4)))
    root = export_lerobot(demos, info, tmp_path / "reach", fps=5)
    features = json.loads((root / "meta/info.json").read_text())["features"]
    assert features["observation.environment_state"]["names"] == [f"object_state.{i}" for i in range(5)]
    assert features["observation.state"]["shape"] == [4]
    back, _ = load_lerobot(root, use_env=False)
    assert set(back.observations) == set(observations)
    for key, values in observations.items():
        np.testing.assert_array_equal(back.observations[key], values)
    np.testing.assert_array_equal(back.actions, demos.actions)


def test_a_damaged_state_layout_gives_one_line_errors(tmp_path):
    demos, info = _demos(np.random.default_rng(5))
    root = export_lerobot(demos, info, tmp_path / "out", fps=5)
    meta = json.loads((root / "meta/info.json").read_text())
    for layout, message in [
        ({"observation.state": [["ee_pos", 3], ["gripper", 2]]}, "adds up to 5 elements"),
        ({"observation.state": [["ee_pos", 0], ["gripper", 4]]}, "is not \\[key, size > 0\\]"),
        ({"observation.images.image": [["image", 3]]}, "names 'observation.images.image'"),
        ({"observation.state": [["ee_pos", 3], ["elbow", 1]]}, "do not match the stored space"),
    ]:
        meta["stochact"]["state_layout"] = layout
        (root / "meta/info.json").write_text(json.dumps(meta))
        with pytest.raises(ValueError, match=message):
            load_lerobot(root, use_env=False)


def test_flat_observations_round_trip_as_observation_state(tmp_path):
    rng = np.random.default_rng(2)
    demos = Demonstrations(rng.random((7, 8)).astype(np.float32), rng.random((7, 2)).astype(np.float32))
    info = DatasetInfo(None, None, {}, None, spaces.Box(0, 1, (8,), np.float32), spaces.Box(0, 1, (2,), np.float32),
                       "data", (EpisodeInfo("demo_0", 0, 7, None, None, None, None),))
    export_lerobot(demos, info, tmp_path / "car", fps=5)
    assert "observation.state" in json.loads((tmp_path / "car/meta/info.json").read_text())["features"]
    back, back_info = load_lerobot(tmp_path / "car")
    np.testing.assert_array_equal(back.observations, demos.observations)
    assert back_info.observation_space == info.observation_space and back_info.env_name is None


def test_a_flat_observation_can_be_both_robot_and_environment_state(tmp_path):
    """The car's line sensors are its only observation; LeRobot's ACT needs a robot state and an environment
    state, so the export can give the one vector as both, and reads it back once."""
    rng = np.random.default_rng(3)
    demos = Demonstrations(rng.random((7, 8)).astype(np.float32), rng.random((7, 2)).astype(np.float32))
    info = DatasetInfo(None, None, {}, None, spaces.Box(0, 1, (8,), np.float32), spaces.Box(0, 1, (2,), np.float32),
                       "data", (EpisodeInfo("demo_0", 0, 7, None, None, None, None),))
    root = export_lerobot(demos, info, tmp_path / "car", fps=5, environment_keys=["observation"], state_keys=["observation"])
    table = pq.read_table(root / "data/chunk-000/file-000.parquet")
    for name in ("observation.state", "observation.environment_state"):
        np.testing.assert_array_equal(np.stack(table.column(name).to_numpy(zero_copy_only=False)), demos.observations)
    back, _ = load_lerobot(root)
    np.testing.assert_array_equal(back.observations, demos.observations)
    with pytest.raises(ValueError, match=r"robot state keys \['sensors'\] are not vector observations"):
        state_layout({"observation": demos.observations}, state_keys=["sensors"])

    data = root / "data/chunk-000/file-000.parquet"
    changed = np.stack(table.column("observation.state").to_numpy(zero_copy_only=False)) + 1
    index = table.schema.get_field_index("observation.state")
    pq.write_table(table.set_column(index, table.schema.field(index), pa.array(list(changed), type=table.schema.field(index).type)), data)
    with pytest.raises(ValueError, match="'observation' is in two state features with different values"):
        load_lerobot(root)


def test_bad_folders_give_one_line_errors(tmp_path):
    _write_foreign(tmp_path / "old")
    info = json.loads((tmp_path / "old/meta/info.json").read_text())
    (tmp_path / "old/meta/info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(ValueError, match="v2.1.*convert"):
        load_lerobot(tmp_path / "old")
    _write_foreign(tmp_path / "short")
    (tmp_path / "short/videos/observation.images.top/chunk-000/file-001.mp4").unlink()
    with pytest.raises(FileNotFoundError, match="file-001.mp4"):
        load_lerobot(tmp_path / "short")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="neither a LeRobot"):
        load_dataset(tmp_path / "empty")
    demos, info = _demos(np.random.default_rng(3))
    with pytest.raises(ValueError, match="not empty"):
        export_lerobot(demos, info, tmp_path / "old", fps=5)

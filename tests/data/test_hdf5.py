"""The robomimic-layout dataset store: round trip, crash safety, foreign files, bad files."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest
from gymnasium import spaces

from stochact.data.hdf5 import ARRAY_OBS_KEY, DemoWriter, load_demonstrations

IMAGE_OBS = spaces.Dict(
    {
        "image": spaces.Box(0, 255, (16, 16, 3), np.uint8),
        "ee_pos": spaces.Box(-1.0, 1.0, (3,), np.float32),
        "gripper": spaces.Box(0.0, 1.0, (1,), np.float32),
    }
)
ARM_ACTIONS = spaces.MultiDiscrete([3, 3, 3, 2])


def _episode(rng: np.random.Generator, steps: int):
    IMAGE_OBS.seed(int(rng.integers(1 << 31)))
    ARM_ACTIONS.seed(int(rng.integers(1 << 31)))
    observations = [IMAGE_OBS.sample() for _ in range(steps)]
    actions = np.stack([ARM_ACTIONS.sample() for _ in range(steps)])
    return observations, actions, rng.normal(size=steps)


def test_round_trip_keeps_every_value_and_the_metadata(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "demos.hdf5"
    episodes = [_episode(rng, steps) for steps in (4, 7, 5)]
    with DemoWriter(path, "stochact/Reach-v0", {"obs_mode": "image"}, "human",
                    observation_space=IMAGE_OBS, action_space=ARM_ACTIONS) as writer:
        for i, (obs, actions, rewards) in enumerate(episodes):
            writer.add_episode(obs, actions, rewards, seed=10 + i, mode=None if i == 0 else f"m{i}", success=i != 1)

    demos, info = load_demonstrations(path)
    assert len(demos) == 16
    assert info.spaces_from == "file"
    assert info.observation_space == IMAGE_OBS and info.action_space == ARM_ACTIONS
    assert info.env_name == "stochact/Reach-v0" and info.env_kwargs == {"obs_mode": "image"}
    assert [(e.seed, e.mode, e.success, e.source, e.length, e.start) for e in info.episodes] == [
        (10, None, True, "human", 4, 0),
        (11, "m1", False, "human", 7, 4),
        (12, "m2", True, "human", 5, 11),
    ]
    np.testing.assert_array_equal(info.episode_index(), np.repeat([0, 1, 2], [4, 7, 5]))
    for key in IMAGE_OBS.spaces:
        expected = np.concatenate([np.stack([o[key] for o in obs]) for obs, _, _ in episodes])
        np.testing.assert_array_equal(demos.observations[key], expected)
        assert demos.observations[key].dtype == IMAGE_OBS[key].dtype
    np.testing.assert_array_equal(demos.actions, np.concatenate([a for _, a, _ in episodes]))
    assert demos.actions.dtype == ARM_ACTIONS.dtype

    with h5py.File(path) as file:  # the robomimic layout itself
        data = file["data"]
        assert list(file) == ["data"] and sorted(data) == ["demo_0", "demo_1", "demo_2"]
        assert data.attrs["total"] == 16
        assert json.loads(data.attrs["env_args"]) == {
            "env_name": "stochact/Reach-v0", "type": 2, "env_kwargs": {"obs_mode": "image"}}
        image = data["demo_1/obs/image"]
        assert image.shape == (7, 16, 16, 3) and image.dtype == np.uint8
        assert image.chunks == (1, 16, 16, 3) and image.compression == "gzip"
        assert data["demo_1"].attrs["num_samples"] == 7
        np.testing.assert_array_equal(data["demo_1/dones"][()], [0, 0, 0, 0, 0, 0, 1])
        np.testing.assert_allclose(data["demo_1/rewards"][()], episodes[1][2])
        assert "mode" not in data["demo_0"].attrs  # unknown = absent; HDF5 has no None


def test_array_observations_and_continuous_actions(tmp_path):
    obs_space = spaces.Box(0.0, 1.0, (8,), np.float32)
    action_space = spaces.Box(0.0, 1.0, (2,), np.float32)
    path = tmp_path / "car.hdf5"
    rng = np.random.default_rng(1)
    obs = [rng.integers(0, 2, 8).astype(np.float32) for _ in range(6)]
    actions = rng.uniform(size=(6, 2)).astype(np.float32)
    with DemoWriter(path, "stochact/LineFollow-v0", {}, observation_space=obs_space, action_space=action_space) as writer:
        writer.add_episode(obs, actions, np.zeros(6), seed=3, mode="early", success=True)
    with h5py.File(path) as file:
        assert list(file["data/demo_0/obs"]) == [ARRAY_OBS_KEY]
    demos, info = load_demonstrations(path)
    assert isinstance(demos.observations, np.ndarray) and demos.observations.shape == (6, 8)
    np.testing.assert_array_equal(demos.actions, actions)
    assert info.action_space == action_space


def test_final_observation_gives_robomimic_next_obs(tmp_path):
    path = tmp_path / "car.hdf5"
    obs = [np.full(8, t, np.float32) for t in range(5)]
    with DemoWriter(path, "stochact/LineFollow-v0", {}) as writer:
        writer.add_episode(obs, np.zeros((5, 2), np.float32), np.zeros(5), seed=0, mode=None, success=True,
                           final_observation=np.full(8, 5, np.float32))
        writer.add_episode(obs, np.zeros((5, 2), np.float32), np.zeros(5), seed=1, mode=None, success=True)
        with pytest.raises(ValueError, match="layout"):
            writer.add_episode(obs, np.zeros((5, 2), np.float32), np.zeros(5), seed=2, mode=None, success=True,
                               final_observation=np.zeros(3, np.float32))
    with h5py.File(path) as file:
        next_obs = file[f"data/demo_0/next_obs/{ARRAY_OBS_KEY}"][()]
        np.testing.assert_array_equal(next_obs[:, 0], [1, 2, 3, 4, 5])  # obs[t + 1], then the final one
        assert "next_obs" not in file["data/demo_1"] and sorted(file["data"]) == ["demo_0", "demo_1"]
    demos, _ = load_demonstrations(path)
    assert len(demos) == 10  # next_obs is robomimic's; our reader takes obs/ only


def test_append_continues_numbering_and_rejects_another_task(tmp_path):
    path = tmp_path / "demos.hdf5"
    rng = np.random.default_rng(2)
    for _ in range(2):
        with DemoWriter(path, "stochact/Reach-v0", {}, observation_space=IMAGE_OBS, action_space=ARM_ACTIONS,
                        append=True) as writer:
            writer.add_episode(*_episode(rng, 3), seed=None, mode=None, success=True)
    _, info = load_demonstrations(path)
    assert [e.name for e in info.episodes] == ["demo_0", "demo_1"]
    with pytest.raises(ValueError, match="cannot append"):
        DemoWriter(path, "stochact/PushPen-v0", {}, append=True)


@pytest.mark.parametrize(
    "bad, match",
    [
        (dict(actions=np.full((4, 4), 5)), "outside its categories"),
        (dict(actions=np.zeros((3, 4), np.int64)), "lengths disagree"),
        (dict(rewards=np.zeros(2)), "lengths disagree"),
    ],
)
def test_add_episode_rejects_bad_episodes(tmp_path, bad, match):
    obs, actions, rewards = _episode(np.random.default_rng(3), 4)
    kwargs = dict(actions=actions, rewards=rewards) | bad
    with DemoWriter(tmp_path / "d.hdf5", "stochact/Reach-v0", {}, observation_space=IMAGE_OBS,
                    action_space=ARM_ACTIONS) as writer:
        with pytest.raises(ValueError, match=match):
            writer.add_episode(obs, seed=0, mode=None, success=True, **kwargs)
        assert writer.num_episodes == 0


def test_writer_rejects_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="source"):
        DemoWriter(tmp_path / "d.hdf5", "stochact/Reach-v0", {}, source="robot")
    with pytest.raises(ValueError, match="JSON"):
        DemoWriter(tmp_path / "d.hdf5", "stochact/Reach-v0", {"f": object()})


# A writer that announces each flushed episode on stdout, then gets interrupted while writing the next.
_WRITER_SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    from stochact.data.hdf5 import DemoWriter
    rng = np.random.default_rng(0)
    with DemoWriter(sys.argv[1], "stochact/Reach-v0", {}) as writer:
        for i in range(1000):
            obs = [{"image": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)} for _ in range(40)]
            writer.add_episode(obs, rng.integers(0, 2, (40, 4)), np.zeros(40), seed=i, mode=None, success=True)
            print(i, flush=True)
    """
)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_writer_leaves_a_readable_file_with_every_finished_episode(tmp_path, sig):
    path = tmp_path / "interrupted.hdf5"
    process = subprocess.Popen(  # with SIGINT's default action, which a shell's background job would have ignored
        [sys.executable, "-c", _WRITER_SCRIPT, str(path)], stdout=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        for _ in range(3):
            finished = int(process.stdout.readline())  # blocks until that episode is flushed
        process.send_signal(sig)  # lands while the next episode is being written
        process.wait(timeout=120)  # it exits at once; the limit only bounds a writer that never stops
    finally:
        process.kill()
    assert process.returncode != 0
    demos, info = load_demonstrations(path, use_env=False)
    assert len(info.episodes) >= finished + 1
    assert [e.seed for e in info.episodes] == list(range(len(info.episodes)))
    assert len(demos) == 40 * len(info.episodes)
    with h5py.File(path) as file:
        assert all(name.startswith("demo_") for name in file["data"])


def _write_foreign_robomimic_file(path, rng):
    """What robosuite/robomimic's conversion scripts write: no seed/mode, float actions, next_obs, states, mask."""
    with h5py.File(path, "w") as file:
        data = file.create_group("data")
        data.attrs["env_args"] = json.dumps(
            {"env_name": "Lift", "type": 1, "env_kwargs": {"has_renderer": False, "control_freq": 20}})
        total = 0
        for i, steps in enumerate((5, 8, 6)):
            demo = data.create_group(f"demo_{i}")
            for group in ("obs", "next_obs"):
                demo.create_dataset(f"{group}/agentview_image", data=rng.integers(0, 256, (steps, 12, 12, 3), dtype=np.uint8))
                demo.create_dataset(f"{group}/robot0_eef_pos", data=rng.normal(size=(steps, 3)))
            demo.create_dataset("actions", data=rng.uniform(-1, 1, (steps, 7)))
            demo.create_dataset("states", data=rng.normal(size=(steps, 32)))
            demo.create_dataset("rewards", data=np.zeros(steps))
            demo.create_dataset("dones", data=np.eye(steps)[-1])
            demo.attrs["num_samples"] = steps
            demo.attrs["model_file"] = "<mujoco/>"
            total += steps
        data.attrs["total"] = total
        file.create_dataset("mask/train", data=np.array([b"demo_0", b"demo_2"]))
        file.create_dataset("mask/valid", data=np.array([b"demo_1"]))


def test_reads_a_robomimic_file_written_by_another_tool(tmp_path):
    path = tmp_path / "lift.hdf5"
    _write_foreign_robomimic_file(path, np.random.default_rng(4))
    demos, info = load_demonstrations(path)
    assert info.spaces_from == "data"  # robosuite's Lift is no Gymnasium env here
    assert info.env_name == "Lift" and info.env_kwargs["control_freq"] == 20
    assert len(demos) == 19 and demos.actions.shape == (19, 7)
    assert set(demos.observations) == {"agentview_image", "robot0_eef_pos"}
    assert info.observation_space["agentview_image"] == spaces.Box(0, 255, (12, 12, 3), np.uint8)
    assert isinstance(info.action_space, spaces.Box) and info.action_space.shape == (7,)
    assert np.all(info.action_space.low >= -1) and np.all(info.action_space.high <= 1)
    assert all(e.seed is None and e.mode is None and e.success is None for e in info.episodes)

    valid, valid_info = load_demonstrations(path, filter_key="valid")
    assert len(valid) == 8 and [e.name for e in valid_info.episodes] == ["demo_1"]
    with pytest.raises(ValueError, match="no filter key 'test'.*train"):
        load_demonstrations(path, filter_key="test")


def test_integer_actions_without_stored_spaces_are_inferred_categorical(tmp_path):
    path = tmp_path / "grid.hdf5"
    with h5py.File(path, "w") as file:
        for i in range(12):  # demo_10 must come after demo_2 (numeric, not lexicographic, order)
            file.create_dataset(f"data/demo_{i}/obs/pos", data=np.full((2, 2), i, dtype=np.float32))
            file.create_dataset(f"data/demo_{i}/actions", data=np.array([[0, 2], [1, 0]]))
    demos, info = load_demonstrations(path)
    assert info.action_space == spaces.MultiDiscrete([2, 3])
    assert [e.name for e in info.episodes][-3:] == ["demo_9", "demo_10", "demo_11"]
    np.testing.assert_array_equal(demos.observations["pos"][::2, 0], np.arange(12))

    with h5py.File(path, "a") as file:
        file["data/demo_0/actions"][0, 0] = -1
    with pytest.raises(ValueError, match="negative"):
        load_demonstrations(path)


def test_bad_files_give_one_line_errors_naming_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.hdf5 does not exist"):
        load_demonstrations(tmp_path / "missing.hdf5")
    garbage = tmp_path / "garbage.hdf5"
    garbage.write_bytes(b"not an hdf5 file" * 64)
    with pytest.raises(ValueError, match="garbage.hdf5 is not a readable HDF5 file"):
        load_demonstrations(garbage)

    good = tmp_path / "good.hdf5"
    with DemoWriter(good, "stochact/Reach-v0", {}, observation_space=IMAGE_OBS, action_space=ARM_ACTIONS) as writer:
        writer.add_episode(*_episode(np.random.default_rng(5), 30), seed=0, mode=None, success=True)
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match="truncated.hdf5 is not a readable HDF5 file") as caught:
        load_demonstrations(truncated)
    assert "\n" not in str(caught.value)

    no_data = tmp_path / "no_data.hdf5"
    with h5py.File(no_data, "w") as file:
        file.create_group("something_else")
    with pytest.raises(ValueError, match="no 'data' group"):
        load_demonstrations(no_data)
    empty = tmp_path / "empty.hdf5"
    with h5py.File(empty, "w") as file:
        file.create_group("data").attrs["env_args"] = "{not json"
    with pytest.raises(ValueError, match="env_args is not valid JSON"):
        load_demonstrations(empty)
    with pytest.raises(ValueError, match="is a directory"):
        load_demonstrations(tmp_path)


def test_mixed_actions_round_trip_flat(tmp_path):
    action_space = spaces.Tuple((spaces.Discrete(2), spaces.Box(0.0, 1.0, (2,), np.float32)))
    obs_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    actions = np.array([[0, 0.25, 0.5], [1, 1.0, 0.0]], np.float32)  # (T, D) flat, in Tuple order
    with DemoWriter(tmp_path / "m.hdf5", "x", {}, observation_space=obs_space, action_space=action_space) as writer:
        writer.add_episode([np.zeros(3, np.float32)] * 2, actions, np.zeros(2), seed=0, mode=None, success=True)
        with pytest.raises(ValueError, match="outside its categories"):
            writer.add_episode([np.zeros(3, np.float32)] * 2, actions + [[2, 0, 0]], np.zeros(2), seed=1, mode=None,
                               success=True)
    demos, info = load_demonstrations(tmp_path / "m.hdf5")
    assert info.action_space == action_space
    np.testing.assert_array_equal(demos.actions, actions)


def test_a_foreign_file_trains(tmp_path):
    import stochact

    path = tmp_path / "lift.hdf5"
    _write_foreign_robomimic_file(path, np.random.default_rng(6))
    demos, info = load_demonstrations(path)
    policy = stochact.make_policy("independent", info.observation_space, info.action_space)
    history = stochact.train(policy, demos, steps=3, batch_size=8, progress=False)
    assert np.isfinite(history[-1]["loss"])
    sample = policy.sample({k: v[:2] for k, v in demos.observations.items()})
    assert sample.shape == (2, 7) and info.action_space.contains(sample[0])


def test_nan_actions_are_refused_naming_the_episode(tmp_path):
    path = tmp_path / "lift.hdf5"
    _write_foreign_robomimic_file(path, np.random.default_rng(5))
    with h5py.File(path, "r+") as file:
        file["data/demo_1/actions"][3, 2] = np.nan
    with pytest.raises(ValueError, match=r"demo_1/actions has a non-finite value \(nan\) at step 3, dimension 2"):
        load_demonstrations(path)


def test_a_dataset_declaring_more_than_it_stores_is_refused_unread(tmp_path):
    path = tmp_path / "lift.hdf5"
    _write_foreign_robomimic_file(path, np.random.default_rng(5))
    with h5py.File(path, "r+") as file:
        del file["data/demo_1/actions"]
        file.create_dataset("data/demo_1/actions", shape=(10**10, 7), dtype=np.float64, chunks=(1, 7))
    with pytest.raises(ValueError, match=r"demo_1/actions declares shape \(10000000000, 7\)"):
        load_demonstrations(path)


def test_written_strings_stay_out_of_the_global_heap(tmp_path):
    """libhdf5 loops forever on a damaged global heap, where h5py would put `str` attributes."""
    path = tmp_path / "demos.hdf5"
    with DemoWriter(path, "stochact/Reach-v0", {}, observation_space=IMAGE_OBS, action_space=ARM_ACTIONS) as writer:
        writer.add_episode(*_episode(np.random.default_rng(5), 3), seed=0, mode="left", success=True)
    with h5py.File(path, "r") as file:
        groups = [file["data"], file["data/demo_0"]]
        assert all(g.attrs.get_id(key).dtype.kind != "O" for g in groups for key in g.attrs)
    assert load_demonstrations(path)[1].episodes[0].mode == "left"


def _flat_dataset(path, steps=4):
    with DemoWriter(path, "stochact/Reach-v0", observation_space=spaces.Box(-1, 1, (3,), np.float32),
                    action_space=spaces.MultiDiscrete([3])) as writer:
        writer.add_episode([np.zeros(3, np.float32)] * steps, np.zeros((steps, 1), np.int64), np.zeros(steps), seed=0,
                           mode=None, success=True)
    return path


def test_bytes_outside_the_file_are_refused_naming_the_node(tmp_path):
    secret = tmp_path / "secret.bin"
    secret.write_bytes(np.arange(12, dtype=np.float32).tobytes())
    cases = {}
    path = cases["external storage"] = _flat_dataset(tmp_path / "external.hdf5")
    with h5py.File(path, "r+") as file:
        del file["data/demo_0/obs/observation"]
        file.create_dataset("data/demo_0/obs/observation", shape=(4, 3), dtype=np.float32, external=[(str(secret), 0, 48)])
    path = cases["virtual dataset"] = _flat_dataset(tmp_path / "virtual.hdf5")
    source = _flat_dataset(tmp_path / "source.hdf5")
    with h5py.File(path, "r+") as file:
        del file["data/demo_0/obs/observation"]
        layout = h5py.VirtualLayout(shape=(4, 3), dtype=np.float32)
        layout[:] = h5py.VirtualSource(str(source), "data/demo_0/obs/observation", shape=(4, 3))
        file.create_virtual_dataset("data/demo_0/obs/observation", layout)
    path = cases["external link"] = _flat_dataset(tmp_path / "link.hdf5")
    with h5py.File(path, "r+") as file:
        del file["data/demo_0/obs/observation"]
        file["data/demo_0/obs/observation"] = h5py.ExternalLink(str(source), "data/demo_0/obs/observation")

    for what, path in cases.items():
        assert len(load_demonstrations(path, allow_external=True)[0]) == 4, what  # the explicit option reads them
        with pytest.raises(ValueError, match=r"data/demo_0/obs/observation is .*own file only") as caught:
            load_demonstrations(path)
        assert str(path) in str(caught.value) and "\n" not in str(caught.value), what


def test_declared_sizes_are_checked_against_the_memory_budget_before_reading(tmp_path):
    path = _flat_dataset(tmp_path / "demos.hdf5", steps=100)
    assert len(load_demonstrations(path, memory_budget=100 * (3 * 4 + 8))[0]) == 100
    with pytest.raises(ValueError, match=r"demo_0/obs/observation needs 1,200 bytes.*memory budget of 1,000 bytes"):
        load_demonstrations(path, memory_budget=1000)
    bomb = tmp_path / "bomb.hdf5"
    with DemoWriter(bomb, "stochact/Reach-v0") as writer:
        writer.add_episode([np.zeros((8, 8, 3), np.uint8)] * 2, np.zeros((2, 1), np.int64), np.zeros(2), seed=0, mode=None, success=True)
    with h5py.File(bomb, "r+") as file:  # 4097-pixel sides, stored as a few compressed bytes
        del file["data/demo_0/obs/observation"]
        file.create_dataset("data/demo_0/obs/observation", shape=(2, 4097, 8, 3), dtype=np.uint8, chunks=(1, 64, 8, 3), compression="gzip")
    with pytest.raises(ValueError, match="declares images of 4097x8; sides are limited to 4096"):
        load_demonstrations(bomb)


def test_inferred_spaces_are_bounded(tmp_path):
    path = tmp_path / "huge_action.hdf5"
    with DemoWriter(path, "fuzz/Unregistered-v0") as writer:  # no stored spaces: they are inferred from the data
        writer.add_episode([np.zeros(3, np.float32)] * 2, np.array([[0], [10**9]]), np.zeros(2), seed=0, mode=None, success=True)
    with pytest.raises(ValueError, match="action space MultiDiscrete.*more than 65536 categories"):
        load_demonstrations(path)

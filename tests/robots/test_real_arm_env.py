"""Scripted sessions on the simulated Dobot and the recorded camera: teleop records, the demonstration trains, the
policy drives back through the same env; the MuJoCo arm through the same driver interface; camera failures."""

import json
import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium
import numpy as np
import pytest
from typer.testing import CliRunner

import stochact
from stochact.data.hdf5 import DemoWriter, load_demonstrations
from stochact.robots import RobotError
from stochact.robots.drive import drive_arm
from stochact.robots.env import make_arm_env
from stochact.teleop.inputs import ArmMapper, Command, Controls
from stochact.teleop.session import Recorder

from tests.robots.conftest import ENV_ID, FAST

# +x three steps, -y two steps while closing the gripper, then up one.
SCRIPT = [[2, 1, 1, 0]] * 3 + [[1, 0, 1, 1]] * 2 + [[1, 1, 2, 1]]
REACHED = np.array([235.0 + 30, -20.0, 40.0 + 10])


def make_env(sim, video, **kwargs):
    return gymnasium.make(ENV_ID, port=sim.port, camera=str(video), image_size=32, **FAST, **kwargs)


def record(env, path, takes=2):
    with DemoWriter(path, ENV_ID, {}, source="human", observation_space=env.observation_space,
                    action_space=env.action_space) as writer:
        recorder = Recorder(env, writer)
        for _ in range(takes):
            recorder.handle(Command.START_FINISH)
            for action in SCRIPT:
                recorder.step(np.array(action))
            np.testing.assert_allclose(recorder.obs["ee_pos"] * 1000, REACHED, atol=0.05)
            recorder.handle(Command.START_FINISH)  # saved; the next take starts from home
    return recorder


def test_teleop_records_trains_and_drives_back(sim, video, tmp_path):
    env = make_env(sim, video)
    try:
        assert env.observation_space["image"].shape == (32, 32, 3)
        recorder = record(env, tmp_path / "demos.hdf5")
        assert recorder.saved == 2
    finally:
        env.close()
    assert not sim.moving
    demos, info = load_demonstrations(tmp_path / "demos.hdf5", use_env=False)
    assert [e.length for e in info.episodes] == [6, 6] and all(e.success for e in info.episodes)
    np.testing.assert_array_equal(demos.actions[:6], SCRIPT)

    policy = stochact.make_policy("autoregressive", info.observation_space, info.action_space)
    stochact.train(policy, demos, steps=120, batch_size=12, progress=False)
    policy.save(tmp_path / "policy")
    report = drive_arm(tmp_path / "policy", f"dobot:{sim.port}", str(video), steps=6, env_options=dict(FAST))
    assert report.steps == 6 and report.success is None
    # The demonstrations are one fixed path from home; the policy has learnt it from the tool's state.
    np.testing.assert_allclose(report.final_position_mm, REACHED, atol=10.01)
    assert not sim.moving


def test_teleop_mapping_uses_the_calibrated_picture_axes(sim, video):
    env = make_env(sim, video)
    try:
        mapper = ArmMapper(env.unwrapped.picture_axes)
        assert mapper(Controls(move=(0.0, 1.0, 0.0))).tolist() == [2, 1, 1, 0]  # up in the picture: the arm's +x
        assert mapper(Controls(move=(1.0, 0.0, 0.0))).tolist() == [1, 0, 1, 0]  # right: its -y
    finally:
        env.close()


def test_the_calibration_file_sets_crop_box_and_home(sim, video, tmp_path):
    from stochact.cli import app

    out = tmp_path / "cal.json"
    result = CliRunner().invoke(app, ["arm-calibrate", "--camera", str(video), "--no-window", "--crop", "60,20,20,20",
                                      "--low", "200,-30,0", "--high", "260,30,60", "--home", "230,0,30",
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["crop"] == [60, 20, 20, 20]
    env = make_env(sim, video, calibration=str(out))
    try:
        obs, _ = env.reset()
        np.testing.assert_allclose(obs["ee_pos"] * 1000, [230, 0, 30], atol=0.05)
        assert obs["image"].min() > 200  # the crop is the white square, wherever the grey background is
        for _ in range(5):  # +x until the box's edge at 260 mm: clipped there, never sent beyond
            obs, *_ = env.step(np.array([2, 1, 1, 0]))
        np.testing.assert_allclose(obs["ee_pos"] * 1000, [260, 0, 30], atol=0.05)
    finally:
        env.close()
    bad = CliRunner().invoke(app, ["arm-calibrate", "--camera", str(video), "--no-window", "--crop", "100,80,50,50"])
    assert bad.exit_code == 1 and "does not fit the camera's 128 x 96 picture" in bad.output


def test_absent_or_frameless_cameras_are_one_line_errors_and_leave_the_arm_alone(sim, tmp_path):
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video" * 100)
    for source, message in (("/nonexistent/cam.avi", "no such video file"), (str(junk), "could not be opened|no frames"),
                            ("97", "could not be opened")):
        with pytest.raises(RobotError, match=message):
            make_env(sim, source)
    assert not any(cmd == 84 for _, cmd, _ in sim.received)  # the camera is opened first: the arm never moved


def test_the_mujoco_arm_through_the_driver_is_the_task_itself():
    task = gymnasium.make("stochact/Reach-v0", image_size=48)
    env = make_arm_env("mujoco:stochact/Reach-v0", image_size=48)
    try:
        expected, _ = task.reset(seed=3)
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(0)
        for _ in range(8):
            np.testing.assert_array_equal(obs["image"], expected["image"])
            np.testing.assert_allclose(obs["ee_pos"], expected["ee_pos"], atol=1e-6)
            np.testing.assert_array_equal(obs["gripper"], expected["gripper"])
            action = np.array([*rng.integers(0, 3, 3), rng.integers(0, 2)])
            expected, reward, terminated, _, info = task.step(action)
            obs, env_reward, env_terminated, _, env_info = env.step(action)
            assert (env_reward, env_terminated, env_info["failure"]) == (reward, terminated, info["failure"])
        assert env.unwrapped.picture_axes.tolist() == [[0, -1], [1, 0]]
    finally:
        env.close()
        task.close()


def test_the_emergency_stop_halts_the_take_and_waits_for_the_operator(sim, video, tmp_path):
    env = make_env(sim, video)
    try:
        with DemoWriter(tmp_path / "demos.hdf5", ENV_ID, {}, source="human", observation_space=env.observation_space,
                        action_space=env.action_space) as writer:
            recorder = Recorder(env, writer)
            recorder.handle(Command.START_FINISH)
            for action in SCRIPT[:3]:
                recorder.step(np.array(action))
            stopped_at = env.unwrapped.driver.state().position
            recorder.handle(Command.EMERGENCY_STOP)
            assert not sim.moving and recorder.discarded == 1 and recorder.actions == []
            recorder.step(np.array(SCRIPT[0]))  # not recording: nothing moves
            np.testing.assert_allclose(env.unwrapped.driver.state().position, stopped_at, atol=0.05)
            recorder.handle(Command.START_FINISH)  # the operator's start homes the arm and begins a take
            np.testing.assert_allclose(recorder.obs["ee_pos"] * 1000, [235.0, 0.0, 40.0], atol=0.05)
            assert recorder.saved == 0
    finally:
        env.close()


def test_drive_command_runs_a_policy_on_the_simulated_dobot(sim, video, tmp_path):
    from stochact.cli import app

    env = make_env(sim, video)
    try:
        record(env, tmp_path / "demos.hdf5", takes=1)
    finally:
        env.close()
    demos, info = load_demonstrations(tmp_path / "demos.hdf5", use_env=False)
    assert info.env_name == ENV_ID
    policy = stochact.make_policy("independent", info.observation_space, info.action_space)
    stochact.train(policy, demos, steps=20, batch_size=6, progress=False)
    policy.save(tmp_path / "policy")
    result = CliRunner().invoke(app, ["drive", str(tmp_path / "policy"), "--arm", f"dobot:{sim.port}",
                                      "--camera", str(video), "--steps", "3"])
    assert result.exit_code == 0, result.output
    assert "drove 3 steps" in result.output and not sim.moving
    neither = CliRunner().invoke(app, ["drive", str(tmp_path / "policy")])
    assert neither.exit_code == 1 and neither.output.strip().splitlines()[-1].startswith("error: drive needs")

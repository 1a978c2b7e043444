"""Headless teleop sessions from scripted input: what lands in the file, and that it trains."""

import os
import types

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium
import numpy as np
import pygame
import pytest
from typer.testing import CliRunner

import stochact
from stochact.data.hdf5 import DemoWriter, load_demonstrations
from stochact.teleop import InputError
from stochact.teleop.inputs import (
    ArmMapper,
    Command,
    Controls,
    KeyboardInput,
    ScriptedInput,
    make_input,
    mapper_for,
)
from stochact.teleop.session import TeleopConfig, TeleopSession

START = Controls(commands=(Command.START_FINISH,))


def drive(left, right, n):
    return [Controls(left_trigger=left, right_trigger=right)] * n


def record(tmp_path, frames, task="stochact/DriveStraight-v0", **config):
    env = gymnasium.make(task, render_mode="rgb_array")
    path = tmp_path / "human.hdf5"
    with DemoWriter(path, task, {}, source="human", observation_space=env.observation_space,
                    action_space=env.action_space) as writer:
        session = TeleopSession(env, ScriptedInput(frames), writer, TeleopConfig(realtime=False, **config))
        saved = session.run()
    env.close()
    return path, saved, session


def test_scripted_session_records_saves_discards_and_redoes(tmp_path):
    frames = (
        [START] + drive(0.5, 0.5, 10) + [START]  # episode seed 0: saved
        + [START] + drive(0.3, 0.3, 4) + [Controls(commands=(Command.DISCARD,))]  # seed 1: dropped
        + [START] + drive(0.2, 0.2, 3) + [Controls(commands=(Command.REDO,))]  # seed 2: retaken
        + [START] + drive(0.6, 0.4, 8) + [START]  # seed 2 again: saved
        + drive(0.9, 0.9, 5)  # idle: not recorded
        + [START] + drive(0.7, 0.7, 3)  # still recording when the window closes: not saved
    )
    path, saved, session = record(tmp_path, frames)
    assert saved == 2 and session.recorder.discarded == 2
    demos, info = load_demonstrations(path)
    assert [e.length for e in info.episodes] == [10, 8]
    assert [e.seed for e in info.episodes] == [0, 2]
    assert {e.source for e in info.episodes} == {"human"}
    expected = np.array([[0.5, 0.5]] * 10 + [[0.6, 0.4]] * 8, dtype=np.float32)
    np.testing.assert_allclose(demos.actions, expected)
    assert demos.observations.shape == (18, 8)

    policy = stochact.make_policy("autoregressive", info.observation_space, info.action_space)
    stochact.train(policy, demos, steps=30, batch_size=8, progress=False)
    assert policy.sample(demos.observations[:4]).shape == (4, 2)


def test_episode_ended_by_the_task_waits_for_the_operator(tmp_path):
    # Hard right: off the 30 cm corridor within seconds. The take then waits; Enter saves it as a failure.
    frames = [START] + drive(0.8, 0.6, 30) + [START]
    path, saved, session = record(tmp_path, frames)
    assert saved == 1
    _, info = load_demonstrations(path)
    episode = info.episodes[0]
    assert episode.success is False and episode.length < 30  # frames after the end were not recorded


def test_max_episodes_ends_the_session(tmp_path):
    frames = [START] + drive(0.5, 0.5, 2) + [START] + [START] + drive(0.5, 0.5, 2) + [START]
    _, saved, session = record(tmp_path, frames, max_episodes=1)
    assert saved == 1 and session.frames == 4


def test_status_line_counts_episodes(tmp_path):
    _, _, session = record(tmp_path, [START] + drive(0.5, 0.5, 2) + [START])
    assert session.recorder.status().startswith("[ready] saved 1 | discarded 0 | episode 2")


def test_arm_mapping_dead_zone_and_gripper_toggle():
    mapper = ArmMapper()  # the picture's right and up are the world's x and y
    assert mapper(Controls(move=(0.3, -0.9, 1.0))).tolist() == [1, 0, 2, 0]
    assert mapper(Controls(move=(-0.6, 0.0, 0.0), toggle_gripper=True)).tolist() == [0, 1, 1, 1]
    assert mapper(Controls()).tolist() == [1, 1, 1, 1]  # the gripper stays closed until toggled again
    mapper.reset({"gripper": np.array([0.0])})
    assert mapper(Controls())[3] == 0
    with pytest.raises(InputError, match="no teleop mapping"):
        mapper_for(types.SimpleNamespace(action_space=gymnasium.spaces.Discrete(4)))
    with pytest.raises(ValueError, match="axes must map"):
        ArmMapper(np.array([[1, 1], [0, 1]]))


def test_arm_mapping_turns_the_picture_into_world_axes():
    mapper = ArmMapper(np.array([[0, -1], [1, 0]]))  # the arm tasks' top camera: right is +y, up is -x
    assert mapper(Controls(move=(0.0, 1.0, 0.0))).tolist() == [0, 1, 1, 0]  # up: -x
    assert mapper(Controls(move=(1.0, 0.0, -1.0))).tolist() == [1, 2, 0, 0]  # right: +y, and down in z
    assert mapper.describe(np.array([0, 2, 0, 1])) == "move up right lower | gripper closed"
    assert mapper.describe(np.array([1, 1, 1, 0])) == "move hold | gripper open"


def test_keyboard_mapping():
    held = set()

    class Keys:
        def __getitem__(self, key):
            return key in held

    source = KeyboardInput(key_state=Keys)
    key = lambda k: pygame.event.Event(pygame.KEYDOWN, key=k)  # noqa: E731
    controls = source.read([key(pygame.K_RETURN), key(pygame.K_SPACE)])
    assert controls.commands == (Command.START_FINISH,) and controls.toggle_gripper
    assert (controls.left_trigger, controls.right_trigger) == (0.0, 0.0)
    held.update({pygame.K_UP, pygame.K_LEFT})
    controls = source.read([key(pygame.K_EQUALS), key(pygame.K_RIGHTBRACKET)])  # throttle 0.55, trim +0.01
    assert controls.left_trigger == pytest.approx(0.55 * 0.4 + 0.01)
    assert controls.right_trigger == pytest.approx(0.55 - 0.01)
    assert controls.move == (-1.0, 1.0, 0.0)
    assert source.read([key(pygame.K_r), key(pygame.K_BACKSPACE)]).commands == (Command.REDO, Command.DISCARD)


def test_unknown_or_missing_input_device():
    with pytest.raises(InputError, match="known inputs: gamepad, keyboard"):
        make_input("joystick9")
    with pytest.raises(InputError, match="no game controller"):
        make_input("gamepad")  # the dummy SDL driver has none


@pytest.fixture
def cli():
    import typer

    from stochact.link.cli import register

    app = typer.Typer()
    register(app)
    return app


@pytest.mark.parametrize("args, message", [
    (["stochact/Nope-v0", "--input", "keyboard"], "unknown task 'stochact/Nope-v0'"),
    (["stochact/DriveStraight-v0", "--input", "wheel"], "unknown input 'wheel'"),
    (["stochact/DriveStraight-v0", "--input", "keyboard", "--car", "127.0.0.1:9", "--key", "/absent/car.key"],
     "no car key at /absent/car.key"),
])
def test_teleop_cli_bad_input_is_one_line(cli, tmp_path, args, message):
    result = CliRunner().invoke(cli, ["teleop", *args, "--out", str(tmp_path / "x.hdf5")])
    assert result.exit_code == 1, result.output
    assert message in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "x.hdf5").exists()


def test_teleop_cli_records_a_file(cli, tmp_path, monkeypatch):
    from stochact.teleop import inputs

    # Real time, as a person would see it: 7 frames at 5 Hz.
    frames = [START] + drive(0.5, 0.5, 2) + [START] + [START] + drive(0.4, 0.4, 1) + [START]
    monkeypatch.setitem(inputs.INPUTS, "scripted", lambda: ScriptedInput(frames))
    out = tmp_path / "cli.hdf5"
    result = CliRunner().invoke(cli, ["teleop", "stochact/DriveStraight-v0", "--out", str(out),
                                      "--input", "scripted", "--seed", "7"])
    assert result.exit_code == 0, result.output
    assert result.output.strip() == f"2 episode(s) saved to {out}"
    _, info = load_demonstrations(out)
    assert [(e.length, e.seed) for e in info.episodes] == [(2, 7), (1, 8)]


def test_ctrl_c_keeps_saved_episodes_readable(tmp_path):
    def frames():
        yield from [START] + drive(0.5, 0.5, 3) + [START] + [START] + drive(0.5, 0.5, 2)
        raise KeyboardInterrupt  # mid-take, as Ctrl-C would arrive

    with pytest.raises(KeyboardInterrupt):
        record(tmp_path, frames())
    demos, info = load_demonstrations(tmp_path / "human.hdf5")
    assert [e.length for e in info.episodes] == [3] and len(demos.actions) == 3


def test_arm_session_records_grid_moves_and_gripper(tmp_path):
    down = Controls(move=(0.0, -1.0, 0.0))  # down in the picture: +x in the world
    frames = ([Controls(toggle_gripper=True), START] + [down] * 3  # a toggle between takes is not kept
              + [Controls(move=(0.0, 0.2, -1.0), toggle_gripper=True)] + [Controls()] * 2 + [START])
    path, saved, _ = record(tmp_path, frames, task="stochact/Reach-v0")
    demos, info = load_demonstrations(path)
    assert saved == 1 and info.episodes[0].length == 6
    # Reach starts with the gripper closed, as its scripted demonstrations do; the toggle opens it.
    assert demos.actions.tolist() == [[2, 1, 1, 1]] * 3 + [[1, 1, 0, 0]] + [[1, 1, 1, 0]] * 2
    ee = demos.observations["ee_pos"]
    assert ee[3, 0] > ee[0, 0]
    assert demos.observations["image"].shape == (6, 150, 150, 3)


def test_gamepad_mapping_triggers_stick_and_buttons():
    from stochact.teleop.inputs import GamepadInput, GamepadLayout

    class Pad:  # an Xbox 360 pad as the xpad driver reports it
        def __init__(self):
            self.axes, self.buttons = [0.0] * 6, [0] * 11

        def get_axis(self, i):
            return self.axes[i]

        def get_button(self, i):
            return self.buttons[i]

        def get_instance_id(self):
            return 0

    pad, lay = Pad(), GamepadLayout()
    source = GamepadInput(joystick=pad)
    assert source.read([]).left_trigger == 0.0  # untouched trigger reads 0.0 raw: released, not half
    pad.axes[lay.left_trigger], pad.axes[lay.right_trigger] = -1.0, 0.5
    pad.axes[lay.stick_x], pad.axes[lay.stick_y] = 0.8, 0.9  # right and down
    pad.buttons[lay.bumper_right] = 1
    press = lambda b: pygame.event.Event(pygame.JOYBUTTONDOWN, button=b, instance_id=0)  # noqa: E731
    controls = source.read([press(lay.button_start), press(lay.button_a), press(lay.button_y)])
    assert (controls.left_trigger, controls.right_trigger) == (0.0, 0.75)
    assert controls.move == (0.8, -0.9, 1.0) and controls.toggle_gripper
    assert controls.commands == (Command.START_FINISH, Command.REDO)
    assert ArmMapper()(controls).tolist() == [2, 0, 2, 1]  # stick right and down, as the keys would
    top_camera = ArmMapper(np.array([[0, -1], [1, 0]]))  # the arm tasks' picture: down is +x, right is +y
    assert top_camera(controls).tolist() == [2, 2, 2, 1]

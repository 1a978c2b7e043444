"""A trained policy and a teleop session driving the simulated car over the link, and the CLI's errors."""

import os
import time

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import stochact
from stochact.data.hdf5 import DemoWriter, load_demonstrations
from stochact.link import LinkError, format_address
from stochact.link.auth import generate_key, write_key
from stochact.link.car_server import CarSimConfig, CarSimServer
from stochact.link.cli import register
from stochact.link.drive import drive
from stochact.link.remote_env import RemoteCarEnv
from stochact.teleop.inputs import Command, Controls, ScriptedInput
from stochact.teleop.session import TeleopConfig, TeleopSession

SCALE = 4.0  # the car and the driver both run 4x faster than real time


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A small autoregressive policy trained on the DriveStraight demonstrator."""
    env = gymnasium.make("stochact/DriveStraight-v0")
    expert = stochact.make_expert(env, seed=0)
    observations, actions = [], []
    for episode in range(4):
        obs, _ = env.reset(seed=episode)
        expert.reset()
        done = False
        while not done:
            action = expert.act()
            observations.append(obs)
            actions.append(action)
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
    policy = stochact.make_policy("autoregressive", env.observation_space, env.action_space)
    stochact.train(policy, stochact.Demonstrations(np.stack(observations), np.stack(actions)),
                   steps=150, batch_size=64, progress=False)
    return policy.save(tmp_path_factory.mktemp("ckpt") / "policy")


@pytest.fixture
def car(key):
    with CarSimServer(CarSimConfig(listen="127.0.0.1:0", time_scale=SCALE), key) as server:
        yield server.start()


def test_trained_policy_drives_the_car_and_stops_it(car, key, checkpoint):
    policy = stochact.load_policy(checkpoint)
    env = RemoteCarEnv(format_address(car.address), key, time_scale=SCALE)
    try:
        report = drive(policy, env, steps=40)
    finally:
        env.close()
    assert report.steps == 40 and report.link["accepted"] >= 30
    x = car.episodes[0].info["distance"] if car.episodes else car.env.unwrapped.car.pose[0]
    assert x > 0.5, f"the car moved only {x:.2f} m in 8 simulated seconds"
    # drive() stops the motors on its way out, before the car's watchdog would (0.125 s wall here).
    watchdog_stops = car.link.counters["watchdog_stops"]
    deadline = time.monotonic() + 0.06
    while car.duties != (0, 0) and time.monotonic() < deadline:
        time.sleep(0.002)
    assert car.duties == (0, 0) and car.link.counters["watchdog_stops"] == watchdog_stops


def test_teleop_over_the_link_records_the_cars_sensors(car, key, tmp_path):
    env = RemoteCarEnv(format_address(car.address), key, render_mode="rgb_array", time_scale=SCALE)
    start = Controls(commands=(Command.START_FINISH,))
    frames = [start] + [Controls(left_trigger=0.5, right_trigger=0.5)] * 6 + [start]
    path = tmp_path / "car.hdf5"
    with DemoWriter(path, "stochact/DriveStraight-v0", {}, source="human",
                    observation_space=env.observation_space, action_space=env.action_space) as writer:
        TeleopSession(env, ScriptedInput(frames), writer, TeleopConfig(realtime=False)).run()
    env.close()
    demos, info = load_demonstrations(path)
    assert info.env_name == "stochact/DriveStraight-v0" and [e.length for e in info.episodes] == [6]
    assert info.episodes[0].success  # saved by the operator: a real car cannot judge itself
    assert car.link.counters["accepted"] >= 6 and car.link.counters["duplicate"] >= 1  # the sensor polls


def test_remote_env_sees_the_line_under_the_car(key):
    config = CarSimConfig(task="stochact/LineFollow-v0", listen="127.0.0.1:0", time_scale=SCALE)
    with CarSimServer(config, key) as server:
        server.start()
        env = RemoteCarEnv(format_address(server.address), key, task="stochact/LineFollow-v0", time_scale=SCALE)
        obs, _ = env.reset()
        with server.lock:
            truth = server.env.unwrapped.car.sensor_bits(server.env.unwrapped.line)
        env.close()
    assert obs.dtype == env.observation_space.dtype and env.observation_space.contains(obs)
    assert 1 <= obs.sum() <= 3 and obs.tolist() == truth.tolist()  # centred on the tape: "00011000"


def test_remote_env_rejects_bad_actions(car, key):
    env = RemoteCarEnv(format_address(car.address), key, time_scale=SCALE)
    env.reset()
    with pytest.raises(ValueError, match="PWM in"):
        env.step(np.array([np.nan, 0.5]))
    env.close()


@pytest.fixture
def cli():
    app = typer.Typer()
    register(app)
    return app


def one_line_error(result, message):
    assert result.exit_code == 1, result.output
    assert message in result.output and "Traceback" not in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1, result.output


def test_cli_car_sim_busy_port(cli, car, key_file):
    result = CliRunner().invoke(cli, ["car-sim", "--listen", format_address(car.address), "--key", str(key_file)])
    one_line_error(result, f"cannot listen on {format_address(car.address)}")


def test_cli_car_sim_runs_and_reports(cli, key_file):
    result = CliRunner().invoke(cli, ["car-sim", "--listen", "127.0.0.1:0", "--duration", "0.3",
                                      "--key", str(key_file)])
    assert result.exit_code == 0, result.output
    assert "car-sim: stochact/DriveStraight-v0 on 127.0.0.1:" in result.output and "bad_mac=0" in result.output


def test_cli_car_sim_window_headless(cli, key_file):
    result = CliRunner().invoke(cli, ["car-sim", "--listen", "127.0.0.1:0", "--duration", "0.3", "--window",
                                      "--key", str(key_file)])
    assert result.exit_code == 0, result.output
    assert "counters:" in result.output


@pytest.mark.parametrize("command", ["car-sim", "drive"])
def test_cli_refuses_to_run_unpaired(cli, checkpoint, tmp_path, command):
    args = {"car-sim": ["car-sim", "--listen", "127.0.0.1:0"],
            "drive": ["drive", str(checkpoint), "--car", "127.0.0.1:9"]}[command]
    missing = tmp_path / "absent.key"
    result = CliRunner().invoke(cli, [*args, "--key", str(missing)])
    one_line_error(result, f"no car key at {missing}")
    assert "stochact car-pair" in result.output and "--insecure" in result.output
    both = CliRunner().invoke(cli, [*args, "--key", str(missing), "--insecure"])
    one_line_error(both, "--insecure and --key exclude each other")


def test_cli_insecure_bench_test_warns_and_drives(cli, checkpoint):
    with CarSimServer(CarSimConfig(listen="127.0.0.1:0", time_scale=SCALE), None) as bench:
        bench.start()
        result = CliRunner().invoke(cli, ["drive", str(checkpoint), "--car", format_address(bench.address),
                                          "--steps", "3", "--time-scale", str(SCALE), "--insecure"])
        accepted = bench.link.counters["accepted"]
    assert result.exit_code == 0, result.output
    assert result.output.startswith("warning: --insecure: no authentication") and accepted >= 3


@pytest.mark.parametrize("args, message", [
    (["--car", "127.0.0.1:9"], "unreachable"),
    (["--car", "nohost"], "HOST:PORT"),
])
def test_cli_drive_bad_car(cli, checkpoint, key_file, args, message):
    one_line_error(CliRunner().invoke(cli, ["drive", str(checkpoint), *args, "--key", str(key_file)]), message)


def test_cli_drive_with_the_wrong_key(cli, car, checkpoint, tmp_path):
    other = write_key(tmp_path / "other.key", generate_key())
    result = CliRunner().invoke(cli, ["drive", str(checkpoint), "--car", format_address(car.address),
                                      "--key", str(other), "--steps", "1"])
    one_line_error(result, "paired with this key?")
    assert car.link.counters["bad_mac"] > 0 and car.link.counters["accepted"] == 0


def test_cli_drive_bad_checkpoint(cli, tmp_path):
    one_line_error(CliRunner().invoke(cli, ["drive", str(tmp_path), "--car", "127.0.0.1:9"]), "not a stochact checkpoint")


def test_cli_drive_runs(cli, car, checkpoint, key_file):
    result = CliRunner().invoke(cli, ["drive", str(checkpoint), "--car", format_address(car.address),
                                      "--steps", "5", "--time-scale", str(SCALE), "--key", str(key_file)])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("drove 5 steps")


def test_drive_refuses_an_arm_policy(car, key):
    arm_policy = stochact.make_policy(
        "independent", gymnasium.spaces.Box(0, 1, (8,)), gymnasium.spaces.MultiDiscrete([3, 3, 3, 2]))
    env = RemoteCarEnv(format_address(car.address), key, time_scale=SCALE)
    with pytest.raises(LinkError, match="train it on a car task"):
        drive(arm_policy, env, steps=1)
    env.close()


@pytest.mark.parametrize("option, value", [("--time-scale", "inf"), ("--time-scale", "nan"), ("--time-scale", "0"),
                                           ("--duration", "inf"), ("--duration", "-1")])
def test_cli_car_sim_refuses_a_time_that_is_not_finite_and_positive(cli, key_file, option, value):
    result = CliRunner().invoke(cli, ["car-sim", "--listen", "127.0.0.1:0", option, value, "--key", str(key_file)])
    one_line_error(result, f"{option} must be a finite number > 0, got {float(value)}")


@pytest.mark.parametrize("value", ["inf", "nan", "-4"])
def test_cli_drive_refuses_a_time_scale_that_is_not_finite_and_positive(cli, tmp_path, key_file, value):
    result = CliRunner().invoke(cli, ["drive", str(tmp_path), "--car", "127.0.0.1:9", "--time-scale", value,
                                      "--key", str(key_file)])
    one_line_error(result, f"--time-scale must be a finite number > 0, got {float(value)}")

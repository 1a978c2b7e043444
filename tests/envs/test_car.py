"""The RC-car model and its two tasks: physics, sensors, Gymnasium conformance, bad input."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import stochact  # noqa: F401  (registers the tasks)
from stochact.envs.car import Car, CarParams, Line, MotorParams, PlainFloor, default_course
from stochact.envs.car.track import Arc

pytestmark = pytest.mark.robotics


CAR_TASKS = ["stochact/DriveStraight-v0", "stochact/LineFollow-v0"]


def test_motor_curve_has_dead_zone_and_inverts():
    motor = MotorParams(max_speed=0.5, dead_zone=0.12, exponent=1.3)
    assert motor.speed(0.1) == 0.0 and motor.speed(1.0) == pytest.approx(0.5)
    speeds = np.linspace(0.01, 0.5, 20)
    np.testing.assert_allclose(motor.speed(motor.pwm(speeds)), speeds, rtol=1e-9)


def test_sampled_cars_have_mismatched_motors_and_matched_curve_goes_straight():
    params = CarParams.sample(np.random.default_rng(0))
    assert params.left != params.right
    assert CarParams.sample(np.random.default_rng(0)) == params  # the car is a function of its seed
    car = Car(params)
    car.step(0.6, 0.6, 3.0)  # equal duties veer on a mismatched car
    assert abs(car.pose[1]) > 0.3
    car.reset()
    left, right = params.matched_pwm(0.3)
    for _ in range(40):
        car.step(left, right, 0.2)
    assert car.pose[0] == pytest.approx(0.3 * 8.0, abs=0.05) and abs(car.pose[1]) < 1e-6


def test_pivot_turn_integrates_exact_arcs():
    params = CarParams()  # identical motors
    car = Car(params)
    duty = params.left.pwm(0.2)
    car.step(0.0, float(duty), 5.0)  # left wheel stopped: circle of radius wheel_base / 2 about it
    x, y, _ = car.pose
    centre = np.array([0.0, params.wheel_base / 2])
    assert np.hypot(x - centre[0], y - centre[1]) == pytest.approx(params.wheel_base / 2, abs=1e-9)


def test_sensor_bits_read_the_line_like_the_paper():
    line = Line([Arc(2.0)])
    car = Car(CarParams())
    car.reset((0.5, 0.0, 0.0))
    assert "".join(map(str, car.sensor_bits(line))) == "00011000"
    car.reset((0.5, -0.03, 0.0))  # car right of the line: the line is under the left sensors
    assert car.sensor_bits(line)[:3].any() and not car.sensor_bits(line)[3:].any()
    assert not car.sensor_bits(PlainFloor()).any()


def test_default_course_length_and_turns_both_ways():
    pieces = default_course()
    line = Line(pieces)
    assert 10.0 <= line.length <= 20.0
    radii = [p.radius for p in pieces if np.isfinite(p.radius)]
    assert min(radii) < 0 < max(radii)


def test_windowed_projection_matches_brute_force():
    line = Line(default_course())
    rng = np.random.default_rng(0)
    points = line.points[rng.integers(0, len(line.points), 300)] + rng.uniform(-0.3, 0.3, (300, 2))
    lateral, along = line.project(points)
    start, end = line.points[:-1], line.points[1:]  # every segment
    seg = end - start
    t = np.clip(np.einsum("nsk,sk->ns", points[:, None] - start, seg) / np.sum(seg**2, axis=1), 0.0, 1.0)
    dist = np.min(np.linalg.norm(points[:, None] - (start + t[..., None] * seg), axis=-1), axis=1)
    np.testing.assert_allclose(np.abs(lateral), dist, atol=1e-12)
    np.testing.assert_allclose(line.project(line.points[::7])[1], line.arclength[::7], atol=1e-9)
    assert np.all((along >= 0) & (along <= line.length))


def test_bad_car_inputs_raise():
    car = Car()
    with pytest.raises(ValueError, match="PWM"):
        car.step(1.2, 0.5, 0.2)
    with pytest.raises(ValueError, match="PWM"):
        car.step(float("nan"), 0.5, 0.2)
    with pytest.raises(ValueError, match="pose"):
        car.reset((0.0, 0.0))
    with pytest.raises(ValueError, match="dead_zone"):
        MotorParams(dead_zone=1.0)


@pytest.mark.parametrize("env_id", CAR_TASKS)
def test_check_env(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped)
    assert env.unwrapped.dt == 0.2 and env.metadata["render_fps"] == 5


@pytest.mark.parametrize("env_id", CAR_TASKS)
def test_seeded_runs_are_identical(env_id):
    def rollout(seed):
        env = gymnasium.make(env_id)
        obs, info = env.reset(seed=seed)
        trace = [obs]
        rng = np.random.default_rng(0)
        for _ in range(30):
            obs, reward, terminated, truncated, info = env.step(rng.uniform(0.3, 0.7, 2).astype(np.float32))
            trace += [obs, [reward], env.unwrapped.car.pose]
            if terminated or truncated:
                break
        return np.concatenate([np.ravel(t) for t in trace])

    np.testing.assert_array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


@pytest.mark.parametrize("env_id", CAR_TASKS)
@pytest.mark.parametrize("action", [[1.1, 0.5], [0.5, -0.01], [np.nan, 0.5], [0.5, 0.5, 0.5], [[0.5, 0.5]]])
def test_bad_actions_raise(env_id, action):
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array(action, dtype=np.float32))


def test_car_is_fixed_per_env_not_per_episode():
    env = gymnasium.make("stochact/DriveStraight-v0")
    params = env.unwrapped.car.params
    env.reset(seed=1)
    env.reset(seed=2)
    assert env.unwrapped.car.params is params
    other = gymnasium.make("stochact/DriveStraight-v0", car_seed=1)
    assert other.unwrapped.car.params != params


def _drive_matched(env, speed):
    pair = env.unwrapped.car.params.matched_pwm(speed).astype(np.float32)
    env.reset(seed=0)
    while True:
        obs, _, terminated, truncated, info = env.step(pair)
        if terminated or truncated:
            return obs, info


def test_drive_straight_success_modes_and_failure():
    env = gymnasium.make("stochact/DriveStraight-v0")
    assert env.unwrapped.MODES == ("slow", "medium", "fast")
    for speed, mode in [(0.22, "slow"), (0.30, "medium"), (0.38, "fast")]:
        obs, info = _drive_matched(env, speed)
        assert info["is_success"] and info["failure"] is None and info["mode"] == mode
        assert not obs.any()  # plain floor: the car senses nothing
    env.reset(seed=0)
    while True:
        _, _, terminated, truncated, info = env.step(np.array([0.6, 0.6], np.float32))  # unmatched pair
        if terminated or truncated:
            break
    assert terminated and not info["is_success"] and info["failure"] == "off_course"


def test_line_follow_straight_ahead_loses_the_line_after_two_seconds():
    env = gymnasium.make("stochact/LineFollow-v0")
    obs, info = env.reset(seed=0)
    assert obs[3:5].all() and info["mode"] is None and env.unwrapped.MODES == ()
    pair = env.unwrapped.car.params.matched_pwm(0.3).astype(np.float32)
    zero_steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(pair)
        zero_steps = 0 if obs.any() else zero_steps + 1
        if terminated or truncated:
            break
    assert terminated and info["failure"] == "lost_line" and not info["is_success"]
    assert zero_steps == 11  # more than 2 s at 5 Hz
    assert 0.5 < info["progress"] < env.unwrapped.line.length


@pytest.mark.parametrize("env_id", CAR_TASKS)
def test_render_draws_the_path(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    pair = env.unwrapped.car.params.matched_pwm(0.3).astype(np.float32)
    for _ in range(5):
        env.step(pair)
    later = env.render()
    assert later.shape == first.shape and (later != first).any(axis=-1).sum() > 50

"""Fetch demonstrators (Gymnasium-Robotics): successful, multimodal, read-only, and their Push routes do
not survive drawing the action dimensions independently."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium
import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from stochact.experts import make_expert
from stochact.experts.base import independent_marginals
from stochact.experts.fetch import PUSH_MODES, PickAndPlaceExpert, PushExpert, read_state

FETCH_EXPERTS = {"FetchPickAndPlace-v4": PickAndPlaceExpert, "FetchPush-v4": PushExpert}


def _make(task: str, seed: int = 0):
    env = gymnasium.make(f"gymnasium_robotics:{task}")
    return env, make_expert(env, seed=seed)


def _sim_state(env) -> list[np.ndarray]:
    data = env.unwrapped.data
    return [np.array(x) for x in (data.qpos, data.qvel, data.mocap_pos, data.ctrl, [data.time])]


def _at_decision(env, expert, seeds=range(10)):
    """Run the Push demonstrator until it rests at the decision point."""
    for seed in seeds:
        env.reset(seed=seed)
        expert.reset()
        for _ in range(20):
            if expert.mode() == "undecided":
                return
            env.step(expert.act())
    raise AssertionError("the Push demonstrator never reached its decision point")


@pytest.mark.parametrize("task, cls", FETCH_EXPERTS.items())
def test_make_expert_returns_the_task_demonstrator(task, cls):
    env, expert = _make(task)
    assert isinstance(expert, cls)


@pytest.mark.parametrize("task", FETCH_EXPERTS)
def test_demonstrator_succeeds(task):
    env, expert = _make(task)
    wins = 0
    for seed in range(4):
        env.reset(seed=100 + seed)
        expert.reset()
        while True:
            _, _, terminated, truncated, info = env.step(expert.act())
            if terminated or truncated:
                break
        wins += bool(info["is_success"])
    assert wins >= 3


@pytest.mark.parametrize("task", FETCH_EXPERTS)
def test_sample_is_bounded_and_leaves_the_simulator_alone(task):
    env, expert = _make(task)
    env.reset(seed=3)
    for _ in range(5):
        env.step(expert.act())
    before = _sim_state(env)
    draws = expert.sample(100)
    assert draws.shape == (100, 4) and draws.dtype == env.action_space.dtype
    assert env.action_space.contains(draws[0]) and np.all(np.abs(draws) <= 1)
    for a, b in zip(before, _sim_state(env)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="n >= 1"):
        expert.sample(0)


def test_keyboard_presses_one_key_at_a_time_in_every_order():
    env, expert = _make("FetchPickAndPlace-v4")
    env.reset(seed=0)
    first_keys = {int(np.flatnonzero(row[:3])[0]) for row in expert.sample(200)}
    assert first_keys == {0, 1, 2}  # at the start every axis needs moving, in any order
    for _ in range(30):
        draws = expert.sample(20)
        assert np.isin(np.abs(draws[:, :3]), np.float32([0.0, 0.3, 1.0])).all()  # exactly, in the action dtype
        assert np.isin(draws[:, 3], [-1.0, 1.0]).all()
        assert (np.count_nonzero(draws[:, :3], axis=1) <= 1).all()
        env.step(draws[0])


def test_push_takes_every_route():
    env, expert = _make("FetchPush-v4")
    routes = set()
    for seed in range(12):
        env.reset(seed=seed)
        expert.reset()
        for _ in range(25):
            if (phase := expert.mode()) in PUSH_MODES:
                routes.add(phase)
                break
            env.step(expert.act())
    assert routes == set(PUSH_MODES)


def _heading_down_through_block(draws: np.ndarray, env) -> np.ndarray:
    """Rows that come down (z < -0.5) while heading within 30 degrees of straight over the block."""
    s = read_state(env.unwrapped)
    to_block = (s.block - s.grip)[:2]
    cosine = draws[:, :2] @ to_block / (np.linalg.norm(draws[:, :2], axis=1) * np.linalg.norm(to_block) + 1e-12)
    return (draws[:, 2] < -0.5) & (cosine > np.cos(np.deg2rad(30)))


def test_push_marginals_come_down_onto_the_block():
    """At the decision point the routes differ in xy and z together: the demonstrator never comes down
    while heading over the block, the independent marginals often do, and doing so shoves the block."""
    env, expert = _make("FetchPush-v4")
    _at_decision(env, expert)
    draws = expert.sample(400)
    rng = np.random.default_rng(0)
    mixed = np.array([independent_marginals(draws, rng) for _ in range(400)])
    assert _heading_down_through_block(draws, env).mean() == 0
    assert _heading_down_through_block(mixed, env).mean() > 0.1

    over = draws[np.abs(draws[:, 2]) < 0.3][0]
    down = draws[draws[:, 2] < -0.5][0]
    displacement = {}
    for name, action in {"over": over, "mixed": np.r_[over[:2], down[2:]]}.items():
        replay_env, replay = _make("FetchPush-v4")  # the same seeds reach the same decision state
        _at_decision(replay_env, replay)
        start = read_state(replay_env.unwrapped).block.copy()
        for _ in range(2):
            replay_env.step(action)
        displacement[name] = np.linalg.norm(read_state(replay_env.unwrapped).block - start)
    assert displacement["over"] < 0.003
    assert displacement["mixed"] > 0.01

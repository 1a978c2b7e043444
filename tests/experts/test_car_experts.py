"""The car demonstrators succeed, and the tasks punish drawing left and right PWM independently."""

import gymnasium
import numpy as np
import pytest

import stochact  # noqa: F401  (registers the tasks)
from stochact.experts import make_expert
from stochact.experts.car import DriveStraightExpert, DriveStraightStyle, LineFollowStyle

pytestmark = pytest.mark.robotics


def _episodes(env, expert, choose, n, seed=0):
    """Run n episodes; `choose(expert)` gives each action. Returns (successes, completion times)."""
    successes, times = [], []
    for episode in range(n):
        env.reset(seed=seed + episode)
        expert.reset()
        while True:
            _, _, terminated, truncated, info = env.step(choose(expert))
            if terminated or truncated:
                break
        successes.append(info["is_success"])
        if info["is_success"]:
            times.append(env.unwrapped.elapsed)
    return np.array(successes), np.array(times)


def demonstrator(expert):
    return expert.act()


def joint(expert):
    """A fresh draw of the demonstrator population's joint (left, right) each step."""
    return expert.sample(1)[0]


def independent(expert):
    """Left and right from two different draws: the demonstrator's own marginals, independently."""
    draws = expert.sample(2)
    return np.array([draws[0, 0], draws[1, 1]], dtype=np.float32)


def test_sample_shapes_and_wide_marginals():
    env = gymnasium.make("stochact/DriveStraight-v0")
    env.reset(seed=0)
    expert = make_expert(env, seed=0)
    draws = expert.sample(500)
    assert draws.shape == (500, 2) and draws.dtype == np.float32
    assert env.action_space.contains(draws[0]) and np.all((draws >= 0) & (draws <= 1))
    assert np.ptp(draws[:, 0]) > 0.2 and np.ptp(draws[:, 1]) > 0.2  # the paper's wide histograms
    assert np.corrcoef(draws.T)[0, 1] > 0.95  # ...along one matched curve
    again = make_expert(env, seed=0)
    np.testing.assert_array_equal(again.sample(500), draws)


def test_drive_straight_demonstrator_and_joint_sampling_succeed():
    env = gymnasium.make("stochact/DriveStraight-v0")
    ok, _ = _episodes(env, make_expert(env, seed=0), demonstrator, 20)
    assert ok.all()
    # A policy sees only zeros, so it cannot correct; sampling the matched curve afresh each step must still work.
    blind = DriveStraightExpert(env, seed=0, style=DriveStraightStyle(heading_gain=0.0, lateral_gain=0.0))
    ok, _ = _episodes(env, blind, joint, 20)
    assert ok.mean() >= 0.95


def test_drive_straight_independent_marginals_fail():
    env = gymnasium.make("stochact/DriveStraight-v0")
    ok, _ = _episodes(env, make_expert(env, seed=0), independent, 50)
    assert ok.mean() <= 0.7  # the paper: 60% for independent sampling


def test_line_follow_joint_finishes_and_independent_is_slower():
    env = gymnasium.make("stochact/LineFollow-v0")
    expert = make_expert(env, seed=0)
    ok, expert_times = _episodes(env, expert, demonstrator, 10)
    assert ok.all()
    ok, joint_times = _episodes(env, expert, joint, 10)
    assert ok.all() and joint_times.mean() < 1.1 * expert_times.mean(), (joint_times, expert_times)
    ok, independent_times = _episodes(env, expert, independent, 10)
    # Against the joint sampler (the same per-step mixing of styles, minus the independence).
    assert ok.mean() < 0.9 or independent_times.mean() >= 1.2 * joint_times.mean()


def test_style_validation():
    with pytest.raises(ValueError, match="speed_range"):
        DriveStraightStyle(speed_range=(0.4, 0.2))
    with pytest.raises(ValueError, match="p_swift"):
        LineFollowStyle(p_swift=1.5)
    env = gymnasium.make("stochact/LineFollow-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="n >= 1"):
        make_expert(env, seed=0).sample(0)

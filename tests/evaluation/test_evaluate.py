"""Evaluation: episode accounting in vector envs, the reported statistics, fidelity, video, errors."""

from __future__ import annotations

import math

import gymnasium
import imageio.v3 as iio
import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.data.collect import collect
from stochact.data.hdf5 import load_demonstrations
from stochact.evaluation.evaluate import (
    EvalResult,
    FidelityConfig,
    demonstration_mode_counts,
    evaluate,
    mode_entropy,
    mode_shares,
    wilson_interval,
)
from tests.gridworld import SIZE, make_grid_expert

pytestmark = pytest.mark.robotics


GRID = "tests.gridworld:GridWorld-v0"
BOX = spaces.Box(0.0, float(SIZE), (2,), np.float32)


class ScriptedGridPolicy:
    """A stand-in with the policy interface: the demonstrator's rule from the observed position.

    `joint=False` samples the two dimensions independently from their marginals (what an independent
    head learns): at the start it emits (1, 1) and (0, 0) half of the time. `stay=True` never moves.
    """

    method = "scripted"

    def __init__(self, joint=True, stay=False, continuous=False, dict_obs=False):
        self.joint, self.stay, self.continuous, self.dict_obs = joint, stay, continuous, dict_obs
        self.observation_space = spaces.Dict({"pos": BOX}) if dict_obs else BOX
        self.action_space = spaces.Box(0.0, 1.0, (2,), np.float32) if continuous else spaces.MultiDiscrete([2, 2])

    def sample(self, obs, generator=None):
        pos = np.asarray(obs["pos"] if self.dict_obs else obs)
        n = len(pos)
        coin = torch.rand(n, 2, generator=generator).numpy() < 0.5
        start = (pos == 0).all(axis=1)
        go_right = (pos[:, 1] == 0) & (pos[:, 0] < SIZE) | (pos[:, 1] == SIZE)
        right = np.where(start, coin[:, 0], go_right)
        up = np.where(start, ~coin[:, 0] if self.joint else coin[:, 1], ~go_right)
        actions = np.stack([right, up], axis=1).astype(np.int64)
        if self.stay:
            actions[:] = 0
        return (actions * 0.8 + 0.1).astype(np.float32) if self.continuous else actions


def test_wilson_interval_known_values():
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    with pytest.raises(ValueError, match="11/10"):
        wilson_interval(11, 10)


def test_mode_entropy():
    assert mode_entropy(["a", "b", "a", "b"], ("a", "b")) == pytest.approx(1.0)
    assert mode_entropy(["a", "a", None], ("a", "b")) == 0.0  # mode collapse
    assert mode_entropy(["a", "b", "c"], ("a", "b", "c", "d")) == pytest.approx(math.log(3) / math.log(4))
    assert mode_entropy(["a"], ("a",)) is None and mode_entropy([], ("a", "b")) is None


@pytest.mark.parametrize("num_envs", [1, 2])
def test_every_episode_counted_once_with_its_seed(num_envs):
    # 5 episodes over 2 workers: one slot idles at the end and must not add a sixth episode.
    result = evaluate(ScriptedGridPolicy(), GRID, {}, 5, seed=40, num_envs=num_envs, fidelity=None)
    assert result.num_envs == num_envs
    assert [(r.episode, r.seed) for r in result.records] == [(i, 40 + i) for i in range(5)]
    assert result.successes == 5 and result.success_rate == 1.0
    assert all(r.steps == 2 * SIZE and r.duration_s == pytest.approx(0.2 * 2 * SIZE) for r in result.records)
    assert result.completion_time_mean_s == pytest.approx(1.2) and result.completion_time_std_s == pytest.approx(0.0)
    for record in result.records:  # paths come from info["position"], start to goal
        assert record.path[0] == [0.0, 0.0] and record.path[-1] == [SIZE, SIZE] and len(record.path) == record.steps + 1
    assert sum(result.modes.values()) == 5 and set(result.modes) == {"right", "up"}


def test_independent_sampling_collides_and_is_off_support():
    joint = evaluate(ScriptedGridPolicy(joint=True), GRID, {}, 40, num_envs=1, expert_fn=make_grid_expert)
    independent = evaluate(ScriptedGridPolicy(joint=False), GRID, {}, 40, num_envs=1, expert_fn=make_grid_expert)
    assert joint.success_rate == 1.0 and joint.failures == {}
    assert 0.0 < independent.success_rate < 0.9
    assert set(independent.failures) == {"collision"} and sum(independent.failures.values()) == 40 - independent.successes
    assert joint.mode_entropy > 0.8

    assert joint.fidelity.metric == "total_variation" and independent.fidelity.metric == "total_variation"
    assert joint.fidelity.off_support_rate == 0.0
    # At the start state half of the independent samples are (1, 1) or (0, 0): the demonstrator never does that.
    assert independent.fidelity.off_support_rate > 0.05
    assert independent.fidelity.mean > joint.fidelity.mean
    assert joint.fidelity.mean < joint.fidelity.floor + 0.05  # as good as the demonstrator's own samples


def test_timeouts_and_no_successes():
    result = evaluate(ScriptedGridPolicy(stay=True), GRID, {}, 3, num_envs=1, fidelity=None)
    assert result.successes == 0 and result.failures == {"timeout": 3}
    assert result.completion_time_mean_s is None and result.mode_entropy is None
    assert result.success_ci95[0] == 0.0 and all(r.steps == 12 for r in result.records)


def test_continuous_actions_use_energy_distance_and_dict_observations_work():
    kwargs = {"continuous": True, "dict_obs": True}
    policy = ScriptedGridPolicy(continuous=True, dict_obs=True)
    result = evaluate(policy, GRID, kwargs, 4, num_envs=1, expert_fn=make_grid_expert,
                      fidelity=FidelityConfig(episodes=1, samples=64))
    assert result.success_rate == 1.0
    assert result.fidelity.metric == "energy_distance" and result.fidelity.states == 2 * SIZE
    assert result.fidelity.mean >= 0.0


def test_result_json_round_trip(tmp_path):
    result = evaluate(ScriptedGridPolicy(joint=False), GRID, {}, 6, num_envs=1, expert_fn=make_grid_expert,
                      fidelity=FidelityConfig(episodes=1, samples=32))
    result.to_json(tmp_path / "eval.json")
    assert EvalResult.from_json(tmp_path / "eval.json") == result
    assert "success" in result.summary()


def test_video_gif(tmp_path):
    path = tmp_path / "rollouts.gif"
    victim = tmp_path / "victim.gif"
    victim.write_bytes(b"someone's file")
    path.symlink_to(victim)  # a planted link is replaced, not written through
    evaluate(ScriptedGridPolicy(), GRID, {}, 1, num_envs=1, fidelity=None, video=path, video_episodes=2)
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == 2 * (2 * SIZE + 1)  # two episodes of 6 steps, plus their first frames
    assert not path.is_symlink() and victim.read_bytes() == b"someone's file"
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        evaluate(ScriptedGridPolicy(), GRID, {}, 1, num_envs=1, fidelity=None, video=tmp_path / "x.avi")


def test_policy_that_does_not_fit_the_task_is_rejected():
    with pytest.raises(ValueError, match="action space does not match"):
        evaluate(ScriptedGridPolicy(continuous=True), GRID, {}, 1, fidelity=None)
    with pytest.raises(ValueError, match="observation space does not match"):
        evaluate(ScriptedGridPolicy(dict_obs=True), GRID, {}, 1, fidelity=None)
    with pytest.raises(ValueError, match="unknown task"):
        evaluate(ScriptedGridPolicy(), "stochact/Nope-v0", {}, 1)
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        evaluate(ScriptedGridPolicy(), GRID, {}, 0)


def test_trained_joint_model_beats_independent_on_the_gridworld(tmp_path):
    torch.set_num_threads(1)
    collect(GRID, 40, out=tmp_path / "grid.hdf5", expert_fn=make_grid_expert, progress=False)
    demos, info = load_demonstrations(tmp_path / "grid.hdf5")
    results = {}
    for method in ("independent", "autoregressive"):
        policy = stochact.make_policy(method, info.observation_space, info.action_space, seed=0)
        stochact.train(policy, demos, steps=300, seed=0, progress=False)
        results[method] = evaluate(policy, GRID, {}, 30, num_envs=1, expert_fn=make_grid_expert,
                                   fidelity=FidelityConfig(episodes=2, samples=128))
    assert results["autoregressive"].success_rate >= 0.9
    assert results["independent"].success_rate < results["autoregressive"].success_rate
    assert results["autoregressive"].fidelity.off_support_rate < results["independent"].fidelity.off_support_rate


def test_mode_shares_of_successes_sit_beside_the_demonstrations():
    assert demonstration_mode_counts(["slow", None, "fast", "slow"]) == {"slow": 2, "fast": 1}
    assert mode_shares({"slow": 1, "medium": 3, "fast": 0}) == {"slow": 0.25, "medium": 0.75, "fast": 0.0}
    assert mode_shares({"slow": 0}) is None
    env = gymnasium.make("stochact/DriveStraight-v0")
    policy = stochact.make_policy("independent", env.observation_space, env.action_space, trunk_sizes=(8,), feature_dim=4)
    result = evaluate(policy, "stochact/DriveStraight-v0", episodes=2, num_envs=1, fidelity=None, diagnostics=None,
                      demonstration_modes={"slow": 1, "fast": 3})
    assert result.demonstration_mode_shares == {"slow": 0.25, "fast": 0.75}
    assert result.mode_shares is None or abs(sum(result.mode_shares.values()) - 1) < 1e-9
    assert EvalResult.from_dict(result.to_dict()).demonstration_mode_shares == {"slow": 0.25, "fast": 0.75}


class SpeedPolicy:
    """Drives DriveStraight straight on its car's matched duties at one speed (m/s), or alternating between
    speeds every `hold` steps (a driver that changes style mid-episode); its actor counts each slot's steps."""

    method = "scripted"

    def __init__(self, speeds, hold=8):
        env = gymnasium.make("stochact/DriveStraight-v0")
        self.observation_space, self.action_space = env.observation_space, env.action_space
        params = env.unwrapped.car.params
        self.duties = np.array([[params.left.pwm(np.array(s)), params.right.pwm(np.array(s))] for s in speeds], np.float32)
        self.hold = hold

    def actor(self, num_envs):
        policy, steps = self, np.zeros(num_envs, dtype=np.int64)

        class Actor:
            def reset(self, slot):
                steps[slot] = 0

            def act(self, observations, generator=None):
                duties = policy.duties[(steps // policy.hold) % len(policy.duties)]  # (num_envs, 2)
                steps[:] += 1
                return duties

        return Actor()


def test_mode_switches_per_episode_sit_beside_the_demonstrators():
    """A driver that holds one speed keeps a style; one alternating between slow and fast speeds switches
    several times; the demonstrator, driving each episode at one speed, rarely switches."""
    env = gymnasium.make("stochact/DriveStraight-v0")
    _, info = env.reset(seed=0)
    assert info["step_mode"] is None and info["mode_switches"] == 0
    run = dict(episodes=3, num_envs=1, fidelity=None, diagnostics=None, demonstrator_episodes=5)
    steady = evaluate(SpeedPolicy([0.3]), "stochact/DriveStraight-v0", **run)
    hopping = evaluate(SpeedPolicy([0.2, 0.4]), "stochact/DriveStraight-v0", **run)
    assert steady.mode_switches_mean <= 1 and hopping.mode_switches_mean >= steady.mode_switches_mean + 2, (
        steady.mode_switches_mean, hopping.mode_switches_mean)
    assert [r.mode_switches for r in hopping.records] and all(r.mode_switches >= 0 for r in hopping.records)
    assert steady.demonstrator_mode_switches_mean == hopping.demonstrator_mode_switches_mean < 2
    assert "mode switches per episode" in hopping.summary() and "demonstrator" in hopping.summary()
    assert EvalResult.from_dict(hopping.to_dict()).mode_switches_mean == hopping.mode_switches_mean
    grid = evaluate(ScriptedGridPolicy(), GRID, {}, 2, num_envs=1, expert_fn=make_grid_expert, fidelity=None)
    assert grid.mode_switches_mean is None and grid.demonstrator_mode_switches_mean is None
    assert "mode switches" not in grid.summary()

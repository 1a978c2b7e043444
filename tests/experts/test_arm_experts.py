"""Arm demonstrators: exact, seeded, successful, and their independent-marginal version is not."""

from __future__ import annotations

import os


os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium
import numpy as np
import pytest

import stochact.envs  # noqa: F401  (registers the tasks)
from stochact.experts import make_expert
from stochact.experts.arm import PickPlaceExpert, PushPenExpert, ReachExpert

pytestmark = pytest.mark.robotics

ARM_EXPERTS = {
    "stochact/Reach-v0": ReachExpert,
    "stochact/PushPen-v0": PushPenExpert,
    "stochact/PickPlace-v0": PickPlaceExpert,
}


def marginal_action(table: dict[tuple, float], nvec: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action whose dimensions are drawn independently from the table's per-dimension marginals."""
    actions = np.array(list(table))
    probs = np.array(list(table.values()))
    return np.array(
        [rng.choice(k, p=np.bincount(actions[:, d], weights=probs, minlength=k)) for d, k in enumerate(nvec)]
    )


def run_episodes(task: str, n: int, marginal: bool, seed0: int = 0) -> list[dict]:
    env = gymnasium.make(task, obs_mode="state")
    expert = make_expert(env, seed=seed0)
    rng = np.random.default_rng(seed0 + 1)
    infos = []
    for ep in range(n):
        env.reset(seed=seed0 + ep)
        expert.reset()
        while True:
            dist = expert.action_distribution()
            action = marginal_action(dist, env.action_space.nvec, rng) if marginal else expert.act()
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                infos.append(info)
                break
    env.close()
    return infos


@pytest.mark.parametrize("task, cls", ARM_EXPERTS.items())
def test_make_expert_returns_the_task_demonstrator(task, cls):
    env = gymnasium.make(task, obs_mode="state")
    assert isinstance(make_expert(env, seed=0), cls)


@pytest.mark.parametrize("task", ARM_EXPERTS)
def test_action_distribution_is_a_distribution_over_valid_actions(task):
    env = gymnasium.make(task, obs_mode="state")
    expert = make_expert(env, seed=0)
    env.reset(seed=1)
    stochastic_states = 0
    for _ in range(40):
        table = expert.action_distribution()
        assert sum(table.values()) == pytest.approx(1.0)
        assert all(p > 0 for p in table.values())
        for action in table:
            assert env.action_space.contains(np.array(action, dtype=np.int64)), action
        stochastic_states += len(table) > 1
        _, _, terminated, truncated, _ = env.step(expert.act())
        if terminated or truncated:
            break
    assert stochastic_states >= 1, "the demonstrator never reached a decision point"


@pytest.mark.parametrize("task", ARM_EXPERTS)
def test_same_seed_same_demonstration(task):
    def actions(seed):
        env = gymnasium.make(task, obs_mode="state")
        expert = make_expert(env, seed=seed)
        env.reset(seed=seed)
        out = []
        for _ in range(25):
            a = expert.act()
            out.append(a)
            if env.step(a)[2]:
                break
        return np.array(out)

    np.testing.assert_array_equal(actions(3), actions(3))


def test_reach_corner_choices_differ_in_two_dimensions():
    """At block 0's corner the three modes are single-axis moves, so their product includes the diagonal."""
    env = gymnasium.make("stochact/Reach-v0", obs_mode="state")
    expert = make_expert(env, seed=0)
    env.reset(seed=0)
    while len(table := expert.action_distribution()) == 1:
        env.step(np.array(next(iter(table))))
    assert set(table) == {(2, 1, 1, 1), (1, 2, 1, 1), (1, 1, 2, 1)}


@pytest.mark.parametrize(
    "task, n, min_success",
    [("stochact/Reach-v0", 12, 12), ("stochact/PushPen-v0", 10, 9), ("stochact/PickPlace-v0", 10, 9)],
)
def test_demonstrator_succeeds(task, n, min_success):
    infos = run_episodes(task, n, marginal=False)
    assert sum(i["is_success"] for i in infos) >= min_success
    modes = {i["mode"] for i in infos}
    declared = gymnasium.make(task).unwrapped.MODES
    # tasks with modes name one for every finished demonstration; the others never do
    assert modes <= set(declared) if declared else modes == {None}


@pytest.mark.parametrize(
    "task, n, max_success, failure",
    [
        ("stochact/Reach-v0", 40, 0.85, "touched_obstacle"),
        ("stochact/PushPen-v0", 25, 0.6, "pen_unrecoverable"),
        ("stochact/PickPlace-v0", 30, 0.75, "misplaced"),
    ],
)
def test_independent_marginals_fail_physically(task, n, max_success, failure):
    """Sampling each dimension from the demonstrator's own marginals breaks the task (200-episode
    figures in benchmarks/bench_arm_envs.py's output; bounds here are loose for the small count)."""
    infos = run_episodes(task, n, marginal=True, seed0=100)
    success = np.mean([i["is_success"] for i in infos])
    assert success <= max_success
    assert any(i["failure"] == failure for i in infos)


def _choices_per_episode(expert, env, seed: int) -> int:
    """States of one demonstrated episode at which the demonstrator has more than one action."""
    env.reset(seed=seed)
    expert.reset()
    choices = 0
    while True:
        choices += sum(p > 0 for p in expert.action_distribution().values()) > 1
        _, _, terminated, truncated, _ = env.step(expert.act())
        if terminated or truncated:
            return choices


def test_options_override_a_demonstrator_s_settings():
    """`make_expert(..., options)` changes that demonstrator only: with both overshoots off, PickPlace never chooses."""
    env = gymnasium.make("stochact/PickPlace-v0", obs_mode="state")
    settings = PickPlaceExpert.settings()
    assert settings == {"P_PICK_OVERSHOOT": 0.5, "P_PLACE_OVERSHOOT": 0.6, "BOTTOM": -4}
    plain = make_expert(env, seed=0, options={"P_PICK_OVERSHOOT": 0, "P_PLACE_OVERSHOOT": 0.0})
    assert sum(_choices_per_episode(plain, env, seed) for seed in range(3)) == 0
    assert sum(_choices_per_episode(make_expert(env, seed=0), env, seed) for seed in range(3)) >= 3
    assert PickPlaceExpert.P_PICK_OVERSHOOT == 0.5  # the class keeps its defaults


@pytest.mark.parametrize(
    "options, match",
    [
        ({"NOPE": 1}, "no setting 'NOPE'; its settings: BOTTOM, P_PICK_OVERSHOOT, P_PLACE_OVERSHOOT"),
        ({"P_PICK_OVERSHOOT": "half"}, "must be a finite number"),
        ({"P_PICK_OVERSHOOT": float("nan")}, "must be a finite number"),
        ({"P_PICK_OVERSHOOT": True}, "must be a finite number"),
        ({"BOTTOM": -3.5}, "must be a whole number"),
    ],
)
def test_bad_options_are_refused(options, match):
    env = gymnasium.make("stochact/PickPlace-v0", obs_mode="state")
    with pytest.raises(ValueError, match=match):
        make_expert(env, seed=0, options=options)

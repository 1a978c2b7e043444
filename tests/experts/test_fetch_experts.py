"""Fetch demonstrators (Gymnasium-Robotics): successful, multimodal, read-only, and neither their Push routes (one
per demonstration) nor PickAndPlace's grasps that slide past survive drawing the action dimensions independently."""

from __future__ import annotations

import os


os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium
import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from stochact.data.collect import collect, expert_seed
from stochact.data.hdf5 import load_demonstrations
from stochact.experts import make_expert
from stochact.experts.base import independent_marginals
from stochact.experts.fetch import PUSH_MODES, PickAndPlaceExpert, PushExpert, block_frame, read_state, way_past

pytestmark = pytest.mark.robotics

FETCH_EXPERTS = {"FetchPickAndPlace-v4": PickAndPlaceExpert, "FetchPush-v4": PushExpert}


def _make(task: str, seed: int = 0, options: dict | None = None):
    env = gymnasium.make(f"gymnasium_robotics:{task}")
    return env, make_expert(env, seed=seed, options=options)


def _sim_state(env) -> list[np.ndarray]:
    data = env.unwrapped.data
    return [np.array(x) for x in (data.qpos, data.qvel, data.mocap_pos, data.ctrl, [data.time])]


@pytest.mark.parametrize("task, cls", FETCH_EXPERTS.items())
def test_make_expert_returns_the_task_demonstrator(task, cls):
    env, expert = _make(task)
    assert isinstance(expert, cls)


def _wins(env, expert, seeds: range) -> int:
    """Episodes of `seeds` that `expert` finishes successfully."""
    wins = 0
    for seed in seeds:
        env.reset(seed=seed)
        expert.reset()
        while True:
            _, _, terminated, truncated, info = env.step(expert.act())
            if terminated or truncated:
                break
        wins += bool(info["is_success"])
    return wins


@pytest.mark.parametrize("task", FETCH_EXPERTS)
def test_demonstrator_succeeds(task):
    env, expert = _make(task)
    assert _wins(env, expert, range(100, 104)) >= 3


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


def _at_the_grasp(env, expert, seed: int) -> None:
    """Run `expert` from episode `seed` until it is lined up at the block with the fingers open, about to close."""
    env.reset(seed=seed)
    expert.reset()
    for _ in range(env.spec.max_episode_steps):
        s = read_state(env.unwrapped)
        target, gripper, _ = expert._plan(s)
        if gripper < 0 and not target.any() and s.finger_width > expert.OPEN_WIDTH:
            return
        env.step(expert.act())
    raise AssertionError("the demonstrator never reached the block")


def test_pick_overshoot_slides_past_the_block_and_back():
    """With `OVERSHOOT` set, the grasp is a choice between closing and sliding the open fingers past the block;
    a slide leaves the block where it was and is undone at the next step, and the demonstrator still succeeds."""
    env, expert = _make("FetchPickAndPlace-v4", options={"OVERSHOOT": 0.5})
    _at_the_grasp(env, expert, seed=3)
    draws = expert.sample(400)
    closes, slides = np.all(draws == [0, 0, 0, -1], axis=1), np.all(draws == [1, 0, 0, 1], axis=1)
    assert np.all(closes | slides) and 0.4 < slides.mean() < 0.6
    block = read_state(env.unwrapped).block
    env.step(np.array([1, 0, 0, 1], dtype=env.action_space.dtype))
    after = read_state(env.unwrapped)
    np.testing.assert_allclose(after.block, block, atol=0.003)
    assert after.grip[0] - block[0] > 0.02 and after.finger_width > expert.OPEN_WIDTH
    back = expert.sample(20)
    assert np.all(back[:, 0] < 0) and np.all(back[:, 1:3] == 0) and np.all(back[:, 3] == 1)
    assert _wins(env, expert, range(100, 104)) >= 3


def test_pick_overshoot_drawn_dimension_by_dimension_closes_on_nothing():
    """The marginals' mixed draw, sliding while closing, shuts the fingers beside the block: no grasp."""
    env, expert = _make("FetchPickAndPlace-v4", options={"OVERSHOOT": 0.5})
    _at_the_grasp(env, expert, seed=3)
    rng = np.random.default_rng(0)
    mixed = np.array([independent_marginals(expert.sample(64), rng) for _ in range(200)])
    assert 0.15 < np.mean((mixed[:, 0] > 0) & (mixed[:, 3] < 0)) < 0.35  # about half of a half: slide and close
    env.step(np.array([1, 0, 0, -1], dtype=env.action_space.dtype))
    for _ in range(3):
        env.step(np.array([0, 0, 1, -1], dtype=env.action_space.dtype))  # lift
    s = read_state(env.unwrapped)
    assert s.finger_width < expert.HELD_WIDTH and s.grip[2] - s.block[2] > 0.05  # shut on nothing, block left below


def _push_experts_by_route(env) -> dict[str, PushExpert]:
    """One Push demonstrator per route, all bound to `env`: the first seeds whose episode draws it."""
    experts = {}
    for seed in range(50):
        expert = PushExpert(env, seed=seed)
        expert.reset()
        experts.setdefault(expert.mode, expert)
    assert set(experts) == set(PUSH_MODES)
    return experts


def _way_past_the_block(env, expert) -> str | None:
    """Run `expert` until it lines up to push: how its grip got past the block (None: it never crossed
    the block's centre line, having started beside or behind it)."""
    along, way = -np.inf, None
    for _ in range(env.spec.max_episode_steps):
        s = read_state(env.unwrapped)
        previous, along = along, block_frame(s).along
        if way is None and previous >= 0 > along:
            way = way_past(s)
        if expert.phase() == "push":
            break
        env.step(expert.act())
    return way


def test_push_draws_a_route_per_episode_and_keeps_it():
    env, expert = _make("FetchPush-v4")
    drawn, passed = set(), 0
    for seed in range(9):
        env.reset(seed=seed)
        expert.reset()
        route = expert.mode
        drawn.add(route)
        way = _way_past_the_block(env, expert)
        assert way in (route, None) and expert.mode == route
        passed += way is not None
    assert drawn == set(PUSH_MODES) and passed >= 6


def test_push_routes_disagree_at_every_step_of_the_approach():
    """While the block is in the way, demonstrators on different routes act differently at every step,
    "over" and going round in two dimensions (climb or straight on; hold push height, swerve) almost
    always; the few exceptions are first steps that head the same way, "over" climbing."""
    env, _ = _make("FetchPush-v4")
    experts = _push_experts_by_route(env)
    steps = two_apart = 0
    for route, driver in experts.items():
        for seed in (0, 2, 3):  # the block straight ahead of the grip at the start
            env.reset(seed=seed)
            for _ in range(env.spec.max_episode_steps):
                if block_frame(read_state(env.unwrapped)).along <= 0 or driver.phase() == "push":
                    break
                actions = {name: expert.act() for name, expert in experts.items()}
                apart = {
                    (a, b): np.count_nonzero(np.abs(actions[a][:3] - actions[b][:3]) > 0.3)
                    for a, b in [("over", "left"), ("over", "right"), ("left", "right")]
                }
                assert min(apart.values()) >= 1, (route, seed, actions)
                steps += 1
                two_apart += apart["over", "left"] >= 2 and apart["over", "right"] >= 2
                env.step(actions[route])
    assert steps > 20 and two_apart >= 0.9 * steps


def test_push_routes_share_the_approach_down_to_the_split_distance(monkeypatch):
    """With `SPLIT_DISTANCE` set, every route drives straight at a block in the way until the grip is that close,
    and only then do they part; the demonstrator still succeeds."""
    monkeypatch.setattr(PushExpert, "SPLIT_DISTANCE", 0.09)
    env, _ = _make("FetchPush-v4")
    experts = _push_experts_by_route(env)
    shared = parted = 0
    for seed in (0, 2, 3):  # the block straight ahead of the grip at the start
        env.reset(seed=seed)
        for _ in range(env.spec.max_episode_steps):
            s = read_state(env.unwrapped)
            frame = block_frame(s)
            if frame.along <= 0 or experts["over"].phase() == "push":
                break
            actions = np.array([expert.act()[:3] for expert in experts.values()])
            spread = np.abs(actions - actions.mean(axis=0)).max()
            if np.hypot(frame.along, frame.across) > 0.09 + 0.01:
                assert spread < 0.2, (seed, actions)  # the same move but for the stick jitter
                shared += 1
            elif np.hypot(frame.along, frame.across) < 0.09:
                parted += spread > 0.3
            env.step(experts["left"].act())
    assert shared >= 3 and parted >= 1
    env.reset(seed=0)
    while True:
        _, _, terminated, truncated, info = env.step(experts["over"].act())
        if terminated or truncated:
            break
    assert info["is_success"]


def test_push_sample_draws_a_fresh_route_per_row():
    env, expert = _make("FetchPush-v4")
    env.reset(seed=0)  # the block straight ahead of the grip
    before = expert.mode
    draws = expert.sample(300)
    s = read_state(env.unwrapped)
    frame = block_frame(s)
    # "over" climbs from the start; going round holds push height and swerves off the straight line to
    # the spot behind the block, to the block's left (+v) or right.
    straight = s.block[:2] - PushExpert.BEHIND * frame.u - s.grip[:2]
    normal = np.array([-straight[1], straight[0]]) * np.sign(frame.v @ [-straight[1], straight[0]])
    swerve = draws[:, :2] @ normal / np.linalg.norm(straight)
    climbing = draws[:, 2] > 0.5
    shares = [climbing.mean(), (~climbing & (swerve > 0.2)).mean(), (~climbing & (swerve < -0.2)).mean()]
    np.testing.assert_allclose(shares, PushExpert.ROUTE_PROBABILITIES, atol=0.08)
    assert expert.mode == before  # the episode's own route is untouched


def _run_push(env, expert, seed: int, marginals: bool, rng) -> tuple[bool, float]:
    """(success, how far (m) the block moved before the first push) of one episode."""
    env.reset(seed=seed)
    expert.reset()
    start = read_state(env.unwrapped).block[:2]
    moved = None
    while True:
        if moved is None and expert.phase() == "push":
            moved = float(np.linalg.norm(read_state(env.unwrapped).block[:2] - start))
        action = independent_marginals(expert.sample(64), rng) if marginals else expert.act()
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            moved = float(np.linalg.norm(read_state(env.unwrapped).block[:2] - start)) if moved is None else moved
            return bool(info["is_success"]), moved


def test_push_marginals_shove_the_block_and_fail():
    """Drawn dimension by dimension, the routes' mixture holds the fingers at the block's height while
    heading at it: the block is shoved before any push, and the task fails far more often."""
    env, expert = _make("FetchPush-v4")
    rng = np.random.default_rng(0)
    seeds = range(200, 208)
    expert_runs = [_run_push(env, expert, seed, False, rng) for seed in seeds]
    marginal_runs = [_run_push(env, expert, seed, True, rng) for seed in seeds]
    expert_wins, marginal_wins = (sum(won for won, _ in runs) for runs in (expert_runs, marginal_runs))
    assert expert_wins >= 7 and max(moved for _, moved in expert_runs) < 0.02
    assert sum(moved > 0.02 for _, moved in marginal_runs) >= 3
    assert marginal_wins <= expert_wins - 2


def test_collect_stores_each_push_demonstration_s_route_as_its_mode(tmp_path):
    """Fetch's info names no mode, so `collect` stores the route the demonstrator drew."""
    collect("gymnasium_robotics:FetchPush-v4", 3, seed=0, out=tmp_path / "push.hdf5", progress=False)
    _, info = load_demonstrations(tmp_path / "push.hdf5")
    env, _ = _make("FetchPush-v4")
    for episode in info.episodes:
        expert = PushExpert(env, seed=expert_seed(episode.seed))
        expert.reset()
        assert episode.mode == expert.mode

"""The arm tasks: Gymnasium API compliance, determinism, clean scenes, physical failures, bad input."""

from __future__ import annotations

import os


os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import stochact.envs  # noqa: F401  (registers the tasks)
from stochact.envs.arm.base import ASSETS

pytestmark = pytest.mark.robotics

ARM_TASKS = ["stochact/Reach-v0", "stochact/PushPen-v0", "stochact/PickPlace-v0"]


def _make(task: str, **kwargs) -> gymnasium.Env:
    return gymnasium.make(task, **kwargs)


@pytest.mark.parametrize("obs_mode", ["image", "state"])
@pytest.mark.parametrize("task", ARM_TASKS)
def test_check_env(task, obs_mode):
    env = _make(task, obs_mode=obs_mode, image_size=64, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("task", ARM_TASKS)
def test_same_seed_same_observations(task):
    def rollout(seed):
        env = _make(task, obs_mode="image", image_size=48)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        actions = np.random.default_rng(3).integers(0, [3, 3, 3, 2], size=(8, 4))
        for a in actions:
            out.append(env.step(a)[0])
        env.close()
        return out

    a, b, c = rollout(5), rollout(5), rollout(6)
    for x, y in zip(a, b):
        for key in x:
            np.testing.assert_array_equal(x[key], y[key])
    assert not np.array_equal(a[0]["image"], c[0]["image"]), "reset layout should depend on the seed"


@pytest.mark.parametrize("scene", sorted(p.name for p in ASSETS.glob("*.xml") if p.name != "arm_common.xml"))
def test_scene_compiles_and_steps_without_warnings(scene):
    model = mujoco.MjModel.from_xml_path(str(ASSETS / scene))
    data = mujoco.MjData(model)
    mujoco.mj_step(model, data, nstep=500)
    warnings = {mujoco.mjtWarning(i).name: w.number for i, w in enumerate(data.warning) if w.number}
    assert not warnings, f"{scene}: MuJoCo warnings {warnings}"
    assert np.all(np.isfinite(data.qpos))


@pytest.mark.parametrize("task", ARM_TASKS)
def test_step_is_5hz_and_info_keys(task):
    env = _make(task, obs_mode="state")
    assert env.unwrapped.dt == pytest.approx(0.2)
    assert env.metadata["render_fps"] == 5
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1, 1, 1, 0]))
    assert set(info) >= {"is_success", "failure", "mode"}
    assert isinstance(info["is_success"], bool)
    assert info["mode"] is None or info["mode"] in env.unwrapped.MODES


@pytest.mark.parametrize(
    "action, match",
    [
        (np.array([3, 1, 1, 0]), "outside"),
        (np.array([1, 1, 1]), "shape"),
        (np.array([1.0, np.nan, 1.0, 0.0]), "finite"),
        (np.array([1.5, 1, 1, 0]), "whole"),
        (np.array([-1, 1, 1, 0]), "outside"),
    ],
)
@pytest.mark.parametrize("task", ARM_TASKS)
def test_bad_action_raises(task, action, match):
    env = _make(task, obs_mode="state")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


@pytest.mark.parametrize("task", ARM_TASKS)
def test_unknown_reset_option_raises(task):
    env = _make(task, obs_mode="state")
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"no_such_option": 1})


@pytest.mark.parametrize("task", ARM_TASKS)
def test_first_frame_keeps_the_episode_s_first_picture(task):
    env = _make(task, obs_mode="image", image_size=48, first_frame=True)
    check_env(env.unwrapped)
    first, _ = env.reset(seed=2)
    np.testing.assert_array_equal(first["first_image"], first["image"])
    obs = first
    for action in np.random.default_rng(0).integers(0, [3, 3, 3, 2], size=(6, 4)):
        obs = env.step(action)[0]
    np.testing.assert_array_equal(obs["first_image"], first["image"])
    assert not np.array_equal(obs["image"], first["image"]), "the tool moved, so the current picture changed"
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(again["first_image"], again["image"])
    assert not np.array_equal(again["first_image"], first["image"])
    env.close()


@pytest.mark.parametrize(
    "kwargs",
    [{"obs_mode": "pixels"}, {"image_size": 4}, {"render_mode": "human"}, {"obs_mode": "state", "first_frame": True}],
)
def test_bad_constructor_arguments_raise(kwargs):
    from stochact.envs.arm.reach import ReachEnv

    with pytest.raises(ValueError):
        ReachEnv(**kwargs)


def test_reach_diagonal_into_corner_touches_the_block():
    """Physics, not a rule on actions: driving the tool straight at block 0's corner ends in contact."""
    env = _make("stochact/Reach-v0", obs_mode="state")
    env.reset(seed=0)
    for _ in range(12):
        _, _, terminated, _, info = env.step(np.array([2, 2, 1, 1]))
        if terminated:
            break
    assert info["failure"] == "touched_obstacle"
    assert not info["is_success"]


def test_reach_lifting_over_the_blocks_is_not_a_touch():
    env = _make("stochact/Reach-v0", obs_mode="state")
    env.reset(seed=0)
    for _ in range(6):
        _, _, terminated, _, info = env.step(np.array([1, 1, 2, 1]))
    for _ in range(12):
        _, _, terminated, _, info = env.step(np.array([2, 2, 1, 1]))
        assert not terminated
    assert info["mode"] == "over"


def _cuboid_pixels(image: np.ndarray) -> int:
    """Pixels of the cuboid's orange in a PickPlace camera image."""
    r, g, b = (image[..., i].astype(int) for i in range(3))
    return int(np.sum((r > 150) & (g > 70) & (g < 170) & (b < 70) & (r - g > 50)))


@pytest.mark.parametrize("seed", [0, 2])
def test_pick_place_camera_sees_the_cuboid_under_the_tool(seed):
    """From pixels, lined up over the cuboid must look different from a step short of it or a step past it: the
    grasp decides whether it is held centred or 1 cm off, and 1 cm off is released outside the hollow."""
    env = _make("stochact/PickPlace-v0", obs_mode="image", image_size=150)
    obs, _ = env.reset(seed=seed)
    whole = _cuboid_pixels(obs["image"])
    to_cube = np.round(env.unwrapped.grid_state()[0]).astype(int)
    for _ in range(abs(to_cube[0])):
        obs = env.step(np.array([1 + np.sign(to_cube[0]), 1, 1, 0]))[0]
    seen = {}
    for _ in range(to_cube[1] + 2):  # along +y at travel height, to one step past the cuboid
        obs = env.step(np.array([1, 2, 1, 0]))[0]
        seen[int(np.round(env.unwrapped.grid_state()[0][1]))] = _cuboid_pixels(obs["image"])
    env.close()
    assert whole >= 30
    assert seen[1] == whole, "a step short of the cuboid, the tool hides none of it"
    assert seen[0] >= whole / 2, f"lined up over the cuboid the camera sees {seen[0]} of its {whole} pixels"
    assert seen[-1] <= seen[0] / 3, "a step past it, the palm hides most of what lined up shows"

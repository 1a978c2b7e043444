"""Arm controls follow the picture, and a human take starts from the scripted demonstrations' gripper state."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium
import numpy as np
import pytest

import stochact  # noqa: F401  (registers the tasks)
from stochact.experts import make_expert
from stochact.teleop.inputs import Controls, mapper_for

ARM_TASKS = ["stochact/Reach-v0", "stochact/PickPlace-v0", "stochact/PushPen-v0"]


def tool_in_picture(image: np.ndarray) -> np.ndarray:
    """(row, col) centre of the tool: the only dark grey in the top camera's picture."""
    pixels = image.astype(int)
    dark_grey = (pixels.max(-1) < 90) & (pixels.max(-1) - pixels.min(-1) < 30)
    assert dark_grey.sum() > 50, "the tool is not in the picture"
    return np.argwhere(dark_grey).mean(axis=0)


@pytest.mark.parametrize("task", ARM_TASKS)
def test_each_direction_moves_the_tool_that_way_in_the_picture(task):
    env = gymnasium.make(task, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    mapper = mapper_for(env)
    mapper.reset(obs)
    # A path clear of every task's objects from its start: up, right, left, down (picture px: rows grow down).
    path = [((0.0, 1.0, 0.0), 2, (-1, 0)), ((1.0, 0.0, 0.0), 3, (0, 1)),
            ((-1.0, 0.0, 0.0), 2, (0, -1)), ((0.0, -1.0, 0.0), 2, (1, 0))]
    where = tool_in_picture(env.render())
    for move, steps, expected in path:
        for _ in range(steps):
            _, _, terminated, _, info = env.step(mapper(Controls(move=move)))
            assert not terminated, info
        now = tool_in_picture(env.render())
        shift = now - where
        moving = int(np.argmax(np.abs(expected)))
        assert np.sign(shift[moving]) == expected[moving] and abs(shift[moving]) > 2.0 * steps, (move, shift)
        assert abs(shift[1 - moving]) < 1.5, (move, shift)  # and not along the other axis
        where = now
    env.close()


@pytest.mark.parametrize("task", ARM_TASKS)
def test_a_human_take_starts_with_the_demonstrators_gripper(task):
    env = gymnasium.make(task, obs_mode="state")
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        mapper = mapper_for(env)
        mapper.reset(obs)
        expert = make_expert(env, seed=seed)
        assert mapper(Controls())[3] == expert.act()[3]
    env.close()

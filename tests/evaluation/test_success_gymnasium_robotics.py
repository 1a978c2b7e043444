"""`evaluate` on real Gymnasium-Robotics tasks scores what a hand count from the env's own info scores.

Needs gymnasium-robotics (which needs mujoco < 3.4); skipped without it.
"""

from __future__ import annotations

import collections

import gymnasium
import numpy as np
import pytest

from stochact.evaluation.evaluate import evaluate


pytest.importorskip("gymnasium_robotics")

pytestmark = pytest.mark.robotics

MAZE = "gymnasium_robotics:PointMaze_UMaze-v3"
MAZE_KWARGS = {"continuing_task": False}  # the episode ends, with info["success"], at the goal
FETCH = "gymnasium_robotics:FetchReach-v4"
EPISODES = 10


class MazeWaypointPolicy:
    """Scripted goal reaching in a point maze (the SamplingPolicy interface): breadth-first search over the
    maze's free cells, then a PD step towards the next cell's centre (the goal itself once in its cell)."""

    def __init__(self, env: gymnasium.Env, gain: float = 10.0, damping: float = 1.0):
        self.observation_space, self.action_space = env.observation_space, env.action_space
        self.maze = env.unwrapped.maze
        self.walls = np.array(self.maze.maze_map) == 1
        self.gain, self.damping = gain, damping

    def _waypoint(self, position: np.ndarray, goal: np.ndarray) -> np.ndarray:
        start, end = (tuple(self.maze.cell_xy_to_rowcol(p)) for p in (position, goal))
        parent = {start: start}
        queue = collections.deque([start])
        while queue and end not in parent:
            row, col = queue.popleft()
            for cell in ((row + 1, col), (row - 1, col), (row, col + 1), (row, col - 1)):
                if not self.walls[cell] and cell not in parent:
                    parent[cell] = (row, col)
                    queue.append(cell)
        if start == end:
            return goal
        cell = end
        while parent[cell] != start:
            cell = parent[cell]
        return self.maze.cell_rowcol_to_xy(np.array(cell))

    def sample(self, obs, generator=None) -> np.ndarray:
        state, goals = np.asarray(obs["observation"]), np.asarray(obs["desired_goal"])  # (B, 4) x, y, vx, vy; (B, 2)
        targets = np.stack([self._waypoint(s[:2], g) for s, g in zip(state, goals)])
        return np.clip(self.gain * (targets - state[:, :2]) - self.damping * state[:, 2:], -1, 1).astype(np.float32)


class FetchReachPolicy:
    """Moves the gripper towards the goal at `gain` x the distance per step (slower gains miss some goals)."""

    def __init__(self, env: gymnasium.Env, gain: float):
        self.observation_space, self.action_space = env.observation_space, env.action_space
        self.gain = gain

    def sample(self, obs, generator=None) -> np.ndarray:
        delta = np.asarray(obs["desired_goal"]) - np.asarray(obs["achieved_goal"])  # (B, 3)
        move = np.clip(self.gain * delta, -1, 1)
        return np.concatenate([move, np.zeros((len(move), 1))], axis=1).astype(np.float32)  # gripper still


def hand_count(policy, env_name: str, env_kwargs: dict, key: str) -> tuple[int, list[int | None]]:
    """Episodes seeded 0, 1, ... run by hand: successes by the final step's info[key], and each episode's
    first successful step."""
    env = gymnasium.make(env_name, **env_kwargs)
    successes, first_steps = 0, []
    for seed in range(EPISODES):
        obs, _ = env.reset(seed=seed)
        first, step, done = None, 0, False
        while not done:
            batch = {k: v[None] for k, v in obs.items()}
            obs, _, terminated, truncated, info = env.step(policy.sample(batch)[0])
            step += 1
            if info[key] and first is None:
                first = step
            done = terminated or truncated
        successes += bool(info[key])
        first_steps.append(first)
    env.close()
    return successes, first_steps


@pytest.mark.parametrize("max_steps", [None, 50])  # 50 steps: too few for some starts
def test_point_maze_scores_what_info_success_counts(max_steps):
    env = gymnasium.make(MAZE, **MAZE_KWARGS)
    policy = MazeWaypointPolicy(env)
    kwargs = MAZE_KWARGS if max_steps is None else {**MAZE_KWARGS, "max_episode_steps": max_steps}
    expected, first_steps = hand_count(policy, MAZE, kwargs, "success")
    result = evaluate(policy, MAZE, MAZE_KWARGS, EPISODES, num_envs=1, fidelity=None, max_steps=max_steps)
    assert result.success_source == "info['success']"
    assert result.successes == expected and expected >= (EPISODES if max_steps is None else 1)
    assert result.failures == ({"timeout": EPISODES - expected} if expected < EPISODES else {})
    assert [r.success_step for r in result.records] == first_steps  # the maze ends the episode at success
    assert result.dt is None and result.completion_steps_mean is not None  # the maze has no dt: steps


@pytest.mark.parametrize("gain", [0.7, 1.5])
def test_fetch_reach_scores_what_the_final_is_success_counts(gain):
    env = gymnasium.make(FETCH)
    policy = FetchReachPolicy(env, gain)
    expected, first_steps = hand_count(policy, FETCH, {}, "is_success")
    result = evaluate(policy, FETCH, {}, EPISODES, num_envs=1, fidelity=None)
    assert result.success_source == "info['is_success']" and result.successes == expected
    assert result.failures == ({"timeout": EPISODES - expected} if expected < EPISODES else {})
    assert all(r.steps == 50 for r in result.records)  # Fetch never terminates: its 50-step limit ends every episode
    if expected == EPISODES:  # a gain that reaches and holds every goal: completion time from the first success
        assert result.completion_time_mean_s == pytest.approx(np.mean(first_steps) * env.unwrapped.dt)
    else:
        assert 0 < expected < EPISODES  # a slow gain misses some goals

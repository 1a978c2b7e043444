"""A tiny two-mode task with a known joint action distribution, for tests that must not depend on the
arm or car tasks. Importable as Gymnasium's `tests.gridworld:GridWorld-v0` (run pytest from the repo root).

The paper's Fig. 1 in miniature: from (0, 0) to (SIZE, SIZE), the demonstrator first commits to going
right (action (1, 0)) or up ((0, 1)), 50/50, then follows the grid's edge. Moving diagonally ((1, 1), what
independent sampling of the two dimensions produces half the time at the start) hits the obstacle and
ends the episode ("collision"); (0, 0) wastes a step.
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

import stochact

SIZE = 3


class GridWorld(gymnasium.Env):
    """Actions MultiDiscrete([2, 2]) = (move right, move up); observation the position, Box (2,) float32
    (or {"pos": ...} with `dict_obs=True`); `continuous=True` makes the action Box([0, 0], [1, 1]),
    each dimension rounded to a move. Episode end: success at (SIZE, SIZE), "collision" on a diagonal
    move, TimeLimit truncation at 12 steps. info["mode"] is the first move's direction."""

    MODES = ("right", "up")
    dt = 0.2
    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, dict_obs: bool = False, continuous: bool = False, render_mode: str | None = None):
        self.dict_obs = dict_obs
        self.render_mode = render_mode
        box = spaces.Box(0.0, float(SIZE), (2,), np.float32)
        self.observation_space = spaces.Dict({"pos": box}) if dict_obs else box
        self.action_space = spaces.Box(0.0, 1.0, (2,), np.float32) if continuous else spaces.MultiDiscrete([2, 2])
        self.pos = np.zeros(2, np.int64)
        self.mode: str | None = None

    def _obs(self):
        pos = self.pos.astype(np.float32)
        return {"pos": pos} if self.dict_obs else pos

    def _info(self, success: bool = False, failure: str | None = None):
        return {"is_success": success, "failure": failure, "mode": self.mode, "position": self.pos.astype(np.float64)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = np.zeros(2, np.int64)
        self.mode = None
        return self._obs(), self._info()

    def step(self, action):
        move = np.rint(np.asarray(action, dtype=np.float64)).astype(np.int64)
        if move.sum() == 2:
            return self._obs(), -1.0, True, False, self._info(failure="collision")
        if self.mode is None and move.any():
            self.mode = "right" if move[0] else "up"
        self.pos = np.minimum(self.pos + move, SIZE)
        success = bool((self.pos == SIZE).all())
        return self._obs(), float(success), success, False, self._info(success=success)

    def render(self):
        image = np.full((SIZE + 1, SIZE + 1, 3), 255, np.uint8)
        image[SIZE - self.pos[1], self.pos[0]] = (200, 0, 0)
        return np.kron(image, np.ones((8, 8, 1), np.uint8))  # 8 px per cell


class GridExpert(stochact.Expert):
    """The two-mode demonstrator: 50/50 right/up at the start, then along the grid's edge."""

    def action_distribution(self) -> dict[tuple, float]:
        if isinstance(self.env.action_space, spaces.Box):
            raise NotImplementedError("continuous GridWorld: use sample(n)")
        x, y = self.env.pos
        if x == 0 and y == 0:
            return {(1, 0): 0.5, (0, 1): 0.5}
        if y == 0 and x < SIZE or y == SIZE:
            return {(1, 0): 1.0}
        return {(0, 1): 1.0}

    def sample(self, n: int) -> np.ndarray:
        if not isinstance(self.env.action_space, spaces.Box):
            return super().sample(n)
        x, y = self.env.pos
        right = self.np_random.random(n) < 0.5 if x == y == 0 else np.full(n, y == 0 and x < SIZE or y == SIZE)
        high = self.np_random.uniform(0.7, 1.0, n)  # rounds to a move
        low = self.np_random.uniform(0.0, 0.3, n)  # rounds to no move
        return np.stack([np.where(right, high, low), np.where(right, low, high)], axis=1).astype(np.float32)


def make_grid_expert(env: gymnasium.Env, seed: int | None = None) -> GridExpert:
    return GridExpert(env, seed=seed)


if "GridWorld-v0" not in gymnasium.registry:
    gymnasium.register("GridWorld-v0", entry_point=GridWorld, max_episode_steps=12)

"""Reach: bring the tool to a target "X" without touching the blocks in the way (paper, Sec. IV-B)."""

from __future__ import annotations

from typing import Any

import numpy as np

from stochact.envs.arm.base import STEP, ArmEnv

# Layout in grid steps (1 cm) from the tool's home. Blocks' footprints grown by the tool's half
# width ("expanded" boxes, half side EXPANDED_HALF) have their edges on half-steps, so grid positions
# pass them 5 mm clear and a diagonal step into a corner cuts 5 mm in.
BLOCK_CENTERS = np.array([[3.5, 3.5], [10.5, 3.5], [3.5, 10.5]])
"""Block 0's corner faces the home position, so the first step is the decision. Blocks 1 and 2 stand
beside it, one step beyond the ends of its two faces, so a tool that went round block 0 by either
side meets a second corner straight away: every state next to a decision is one where the tool moves
along a single axis, which keeps the decisions learnable from 15 demonstrations."""
TARGET = np.array([17.0, 17.0])
BLOCK_HALF = 0.018
"""Block half side (m); blocks are 6 cm tall."""
BLOCK_HEIGHT = 0.06
TOOL_HALF = 0.012
"""Half width of the closed tool's footprint (palm), m."""
EXPANDED_HALF = (BLOCK_HALF + TOOL_HALF) / STEP
SUCCESS_RADIUS = 0.02


class ReachEnv(ArmEnv):
    """Reach a target marked "X" while never touching three blocks placed between tool and target.

    ## Description
    The tool starts at its home position 1.5 cm above the table, facing the corner of a 6 cm tall
    block that stands on the straight line to the target; two more blocks stand beside it, where a
    tool that went around the first block by either side meets them. Demonstrators pass each block
    to the right or downward (in image coordinates) or lift over it, choosing at the block's corner.

    ## Action Space
    `MultiDiscrete([3, 3, 3, 2])`: index 0/1/2 moves the tool by -1/0/+1 cm along x, y, z (world
    axes; in the top image +y is right and +x is down); the last entry opens (0) or closes (1) the
    gripper. Moves are clipped to the workspace.

    ## Observation Space
    `Dict`: `image` (S, S, 3) uint8 from the top camera, or with `obs_mode="state"`
    `object_state` float32 (8,) = target (x, y) then the three blocks' centres (x, y), relative to
    the tool (object - tool), m;
    `ee_pos` float32 (3,) tool position (m); `gripper` float32 (1,) 0 open / 1 closed.

    ## Rewards
    1 on the step that reaches the target, else 0.

    ## Starting State
    Tool at home with the gripper closed. Each block is placed within 1.5 mm of its nominal spot and
    the target within 8 mm in x and y (from `np_random`); larger block shifts would move the
    decision points off the tool's grid.

    ## Episode End
    Success (terminated) when the tool is within 2 cm of the target point (1.5 cm above the "X").
    Failure (terminated, `info["failure"] = "touched_obstacle"`) on any MuJoCo contact between the
    tool and a block. Truncation by the registered time limit.

    ## Arguments
    `obs_mode` ("image" | "state"), `image_size` (int, default 150), `render_mode` (None |
    "rgb_array"). `info["mode"]`: "right", "down" or "over", from where the tool passed block 0.
    """

    SCENE = "reach.xml"
    HOME = (-0.085, -0.085, 0.015)
    GRID_LOW = (-3, -3, -1)
    GRID_HIGH = (22, 22, 8)
    MODES = ("right", "down", "over")

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        m = self.model
        self._block_bodies = [m.body(f"obstacle_{i}").id for i in range(3)]
        self.block_geoms = np.array([m.geom(f"obstacle_{i}").id for i in range(3)])
        self._target_body = m.body("target").id
        self.block_centers = np.zeros((3, 2))  # m, world
        self.target = np.zeros(3)  # m, world; z at the tool's working height
        self._touched = False

    def _object_state_size(self) -> int:
        return 8

    def _reset_task(self, options: dict[str, Any]) -> None:
        rng = self.np_random
        grid_centers = BLOCK_CENTERS + rng.uniform(-0.15, 0.15, size=(3, 2))
        self.block_centers = self.home[:2] + STEP * grid_centers
        for body, xy in zip(self._block_bodies, self.block_centers):
            self.model.body_pos[body] = (xy[0], xy[1], BLOCK_HEIGHT / 2)
        target_xy = self.home[:2] + STEP * (TARGET + rng.uniform(-0.8, 0.8, size=2))
        self.target = np.array([target_xy[0], target_xy[1], self.home[2]])
        self.model.body_pos[self._target_body] = (target_xy[0], target_xy[1], 0.0)
        self.gripper_closed = True
        self._touched = False

    def _object_state(self) -> np.ndarray:
        tool = self.ee_pos[:2]  # relative to the tool, as Fetch's object_rel_pos: decisions depend on offsets
        return np.concatenate([self.target[:2] - tool, (self.block_centers - tool).ravel()])

    def _after_substeps(self) -> None:
        if not self._touched and self.geom_contact(self.tool_geoms, self.block_geoms):
            self._touched = True

    def _evaluate(self) -> tuple[bool, str | None]:
        ee = self.ee_pos
        if self.mode is None:
            self.mode = self._pass_side(ee)
        if self._touched:
            return False, "touched_obstacle"
        return bool(np.linalg.norm(ee - self.target) <= SUCCESS_RADIUS), None

    def _pass_side(self, ee: np.ndarray) -> str | None:
        """Which way the tool is passing block 0, judged from where it is relative to the block."""
        lo = self.block_centers[0] - EXPANDED_HALF * STEP
        hi = self.block_centers[0] + EXPANDED_HALF * STEP
        in_x, in_y = lo[0] <= ee[0] <= hi[0], lo[1] <= ee[1] <= hi[1]
        if in_x and in_y:
            return "over"
        if in_y and ee[0] < lo[0]:
            return "right"  # beside the block's low-x face, i.e. went +y (image right) first
        if in_x and ee[1] < lo[1]:
            return "down"  # beside the low-y face: went +x (image down) first
        return None

    # -- read by the demonstrator -----------------------------------------------------------------
    def grid_layout(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        """(expanded block boxes (3, 4) [x0, x1, y0, y1], target (3,), block top, tool) in grid steps."""
        c = (self.block_centers - self.home[:2]) / STEP
        boxes = np.stack([c[:, 0] - EXPANDED_HALF, c[:, 0] + EXPANDED_HALF, c[:, 1] - EXPANDED_HALF,
                          c[:, 1] + EXPANDED_HALF], axis=1)
        target = (self.target - self.home) / STEP
        top = (BLOCK_HEIGHT - self.home[2]) / STEP
        return boxes, target, top, self.grid.astype(np.float64)

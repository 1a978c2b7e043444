"""PickPlace: pick up a cuboid and place it inside the hollow of a target "O" (paper, Sec. IV-B)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from stochact.envs.arm.base import STEP, ArmEnv

if TYPE_CHECKING:
    import mujoco

CUBE_HOME = np.array([0.0, -0.08])
TARGET_HOME = np.array([0.0, 0.06])
CUBE_HALF = np.array([0.01, 0.005, 0.015])
PLACE_TOLERANCE = 0.004
"""Largest cube-centre offset (m) that keeps its whole footprint (half diagonal 1.12 cm) inside
the hollow (radius 1.65 cm)."""
LIFTED = 0.01
"""Cube bottom height (m) above which it counts as picked up."""
SLIM_TOOL_HALF_WIDTH = 0.003
"""Half width (m) of the palm and the stem along y (the shared tool's palm is 2.4 cm square). The paper picks and
places with another arm than it reaches and pushes with (a Dobot Magician). Under the wide palm the 1 cm deep cuboid
vanishes from the top camera, so a policy from pixels cannot tell a tool lined up with it from one a step off; the
grasp then holds it 1 cm off centre, and it is released outside the hollow."""


class PickPlaceEnv(ArmEnv):
    """Pick up a cuboid with two fingers and place it, released and resting, inside a target "O".

    ## Description
    A 2 x 1 x 3 cm cuboid stands on the table; 14 cm further along +y (right in the image) a red
    "O" is drawn on the table. The tool grasps by friction between its two position-controlled
    fingers (no weld); its palm is slimmer than the cuboid is deep, so the top camera still sees
    the cuboid with the tool right above it (`SLIM_TOOL_HALF_WIDTH`). Demonstrators sometimes
    slide one step past the cuboid before closing, or slide it one step (diagonally) past the
    target before releasing, and correct at the next step.
    The fingers take 0.25 s for a full stroke, so a release made while moving drags the cuboid.

    ## Action Space
    `MultiDiscrete([3, 3, 3, 2])`: -1/0/+1 cm along x, y, z and gripper open (0) / closed (1).

    ## Observation Space
    `Dict`: `image` (S, S, 3) uint8 top view, or with `obs_mode="state"` `object_state` float32 (5,)
    = cuboid centre (x, y, z) and target centre (x, y) relative to the tool (m); `ee_pos` float32 (3,);
    `gripper` (1,).

    ## Rewards
    1 on the step the cuboid rests released inside the hollow, else 0.

    ## Starting State
    Tool 4 cm behind the cuboid and 4 cm above the table, open. Cuboid and target each shift by
    -1, 0 or 1 cm along x and y plus up to 1 mm of jitter (`np_random`).

    ## Episode End
    Success (terminated): the cuboid rests upright on the table with its centre within 4 mm of the
    target's (its footprint inside the hollow), untouched by the open fingers. Failure (terminated):
    `"dropped"` when a cuboid that was lifted falls out of the fingers or tips over,
    `"misplaced"` when, lifted once, it is back on the table untouched outside the hollow.

    ## Arguments
    `obs_mode`, `image_size`, `render_mode`, `first_frame` as for every arm task. The task has no discrete modes
    (`MODES = ()`, `info["mode"]` stays None).
    """

    SCENE = "pick_place.xml"
    HOME = (0.0, -0.12, 0.043)
    GRID_LOW = (-8, -3, -4)
    GRID_HIGH = (8, 24, 3)
    MODES = ()

    def _scene(self) -> mujoco.MjSpec:
        spec = super()._scene()
        palm, stem = spec.geom("palm"), spec.geom("stem")
        palm.size = [palm.size[0], SLIM_TOOL_HALF_WIDTH, palm.size[2]]
        stem.size = [SLIM_TOOL_HALF_WIDTH, stem.size[1], 0.0]
        return spec

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        m = self.model
        self._cube_qpos = m.joint("cube").qposadr[0]
        self._cube_qvel = m.joint("cube").dofadr[0]
        self._cube_body = m.body("cube").id
        self._target_body = m.body("target").id
        self.cube_geoms = np.array([m.geom("cube").id])
        self._table = np.array([m.geom("table").id])
        self.target = np.zeros(2)
        self._was_lifted = False

    def _object_state_size(self) -> int:
        return 5

    def _reset_task(self, options: dict[str, Any]) -> None:
        rng = self.np_random
        cube = CUBE_HOME + STEP * (rng.integers(-1, 2, size=2) + rng.uniform(-0.1, 0.1, size=2))
        self.target = TARGET_HOME + STEP * (rng.integers(-1, 2, size=2) + rng.uniform(-0.1, 0.1, size=2))
        self.data.qpos[self._cube_qpos : self._cube_qpos + 7] = (cube[0], cube[1], CUBE_HALF[2], 1, 0, 0, 0)
        self.model.body_pos[self._target_body] = (self.target[0], self.target[1], 0.0)
        self.gripper_closed = False
        self._was_lifted = False

    @property
    def cube_pos(self) -> np.ndarray:
        return self.data.xpos[self._cube_body].copy()

    def holding(self) -> bool:
        """Both fingers touch the cuboid (a friction grasp, as far as contacts tell)."""
        f_l, f_r = self.finger_geoms
        return self.geom_contact(np.array([f_l]), self.cube_geoms) and self.geom_contact(
            np.array([f_r]), self.cube_geoms
        )

    def _object_state(self) -> np.ndarray:
        tool = self.ee_pos  # relative to the tool, as Fetch's object_rel_pos
        return np.concatenate([self.cube_pos - tool, self.target - tool[:2]])

    def _evaluate(self) -> tuple[bool, str | None]:
        pos = self.cube_pos
        bottom = pos[2] - CUBE_HALF[2]
        upright = self.data.xmat[self._cube_body][8] > np.cos(np.deg2rad(20))
        touched = self.geom_contact(self.finger_geoms, self.cube_geoms)
        if bottom > LIFTED:
            self._was_lifted = True
        if not self._was_lifted:
            return False, ("dropped" if not upright else None)
        if not upright:
            return False, "dropped"
        on_table = bottom < 0.002 and self.geom_contact(self.cube_geoms, self._table)
        if not on_table:
            return False, (None if touched else ("dropped" if bottom > 0.005 else None))
        if touched:
            return False, None
        if np.linalg.norm(pos[:2] - self.target) > PLACE_TOLERANCE:
            return False, "misplaced"  # let go on the table outside the hollow
        still = np.linalg.norm(self.data.qvel[self._cube_qvel : self._cube_qvel + 3]) < 0.02
        return bool(still and not self.gripper_closed), None

    def grid_state(self) -> tuple[np.ndarray, np.ndarray, float, bool]:
        """(cube xy, target xy) relative to the commanded tool in grid steps, cube bottom (m), holding."""
        tool = self.commanded_pos[:2]
        pos = self.cube_pos
        return (pos[:2] - tool) / STEP, (self.target - tool) / STEP, pos[2] - CUBE_HALF[2], self.holding()

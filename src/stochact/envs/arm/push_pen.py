"""PushPen: push a pen lying on the table by at least 30 cm (paper, Sec. IV-B)."""

from __future__ import annotations

from typing import Any

import numpy as np

from stochact.envs.arm.base import STEP, ArmEnv

PEN_HOME = np.array([0.0, -0.10])
"""Nominal pen centre (m); the tool's home is 4 cm towards the pen's +x tip and 3 cm behind it."""
SUCCESS_DISTANCE = 0.30
UNRECOVERABLE_YAW = np.deg2rad(45.0)
"""A pen turned this far from across the push direction is on its way to parallel to the tool's
motion: pushed further it only turns more (measured: an off-centre closed-tool push saturates near
60-70 degrees with the tool sliding along it), so the episode ends there."""
PEN_HALF_LENGTH = 0.065


class PushPenEnv(ArmEnv):
    """Push a pen across the table with the two-finger tool.

    ## Description
    A 13 cm pen (capsule) lies across the push direction (+y, to the right in the image). With the
    fingers open the tool is a fork whose two prongs straddle the pen's middle and push it straight;
    closed it is a single 1.2 cm pusher, and a push more than a centimetre off the pen's middle turns
    the pen (MuJoCo contacts and friction; nothing is scripted). Demonstrators push with the fork
    2 cm from the pen's middle towards one tip and, at every pushing step, either push forward or
    back off and reposition at the same spot towards the other tip (a zig-zag, as people push pens).

    ## Action Space
    `MultiDiscrete([3, 3, 3, 2])`: -1/0/+1 cm along x, y, z and gripper open (0) / closed (1).

    ## Observation Space
    `Dict`: `image` (S, S, 3) uint8 top view, or with `obs_mode="state"` `object_state` float32 (6,)
    = pen centre relative to the tool (x, y), (cos, sin) of the pen's yaw, the pen's travel from its
    start (x, y) (m); `ee_pos` float32 (3,);
    `gripper` float32 (1,).

    ## Rewards
    1 on the step the pen has moved 30 cm from where it started, else 0.

    ## Starting State
    Tool at home (closed). The pen's centre shifts by -1, 0 or 1 cm along x and y plus up to 1 mm of
    jitter, and its yaw by up to 2 degrees (`np_random`).

    ## Episode End
    Success (terminated) when the pen's centre is 30 cm from its start. Failure (terminated,
    `info["failure"] = "pen_unrecoverable"`) when its yaw leaves +-45 degrees. Truncation by the time
    limit.

    ## Arguments
    `obs_mode`, `image_size`, `render_mode`, `first_frame` as for every arm task. `info["mode"]`: "reposition" once
    the tool has touched the pen more than 1.5 cm from its middle on both sides, "forward" when the
    pen has gone half way having been pushed on one side only.
    """

    SCENE = "push_pen.xml"
    HOME = (0.04, -0.13, 0.003)
    GRID_LOW = (-12, -4, 0)
    GRID_HIGH = (12, 42, 6)
    MODES = ("forward", "reposition")

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        m = self.model
        self._pen_qpos = m.joint("pen").qposadr[0]
        self._pen_body = m.body("pen").id
        self.pen_geoms = np.array([m.geom("pen").id])
        self.pen_start = np.zeros(2)
        self._contact_u: list[float] = []

    def _object_state_size(self) -> int:
        return 6

    def _reset_task(self, options: dict[str, Any]) -> None:
        rng = self.np_random
        xy = PEN_HOME + STEP * (rng.integers(-1, 2, size=2) + rng.uniform(-0.1, 0.1, size=2))
        yaw = np.deg2rad(rng.uniform(-2.0, 2.0))
        self.data.qpos[self._pen_qpos : self._pen_qpos + 3] = (xy[0], xy[1], 0.006)
        self.data.qpos[self._pen_qpos + 3 : self._pen_qpos + 7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        self.pen_start = xy.copy()
        self.gripper_closed = True
        self._contact_u = []

    @property
    def pen_pose(self) -> tuple[np.ndarray, float]:
        """(centre xy (m), yaw (rad, 0 = lying along x))."""
        q = self.data.qpos[self._pen_qpos + 3 : self._pen_qpos + 7]
        yaw = np.arctan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
        return self.data.xpos[self._pen_body][:2].copy(), float(yaw)

    def _object_state(self) -> np.ndarray:
        xy, yaw = self.pen_pose
        # Relative to the tool (as Fetch's object_rel_pos), and the pen's travel so far.
        return np.concatenate([xy - self.ee_pos[:2], [np.cos(yaw), np.sin(yaw)], xy - self.pen_start])

    def _after_substeps(self) -> None:
        if self.mode is None and self.geom_contact(self.tool_geoms, self.pen_geoms):
            xy, yaw = self.pen_pose
            axis = np.array([np.cos(yaw), np.sin(yaw)])
            self._contact_u.append(float((self.ee_pos[:2] - xy) @ axis))

    def _evaluate(self) -> tuple[bool, str | None]:
        xy, yaw = self.pen_pose
        if self.mode is None and self._contact_u:
            touched_both_halves = min(self._contact_u) < -1.5 * STEP < 1.5 * STEP < max(self._contact_u)
            if touched_both_halves:
                self.mode = "reposition"
            elif np.linalg.norm(xy - self.pen_start) >= SUCCESS_DISTANCE / 2:
                self.mode = "forward"
        # the pen is symmetric: yaw is only defined modulo pi
        tilt = abs((yaw + np.pi / 2) % np.pi - np.pi / 2)
        if tilt > UNRECOVERABLE_YAW:
            return False, "pen_unrecoverable"
        return bool(np.linalg.norm(xy - self.pen_start) >= SUCCESS_DISTANCE), None

    def pen_relative_grid(self) -> tuple[float, float, float]:
        """(du, dv, tilt): commanded tool position minus pen centre in grid steps, and pen tilt (rad)."""
        xy, yaw = self.pen_pose
        d = (self.commanded_pos[:2] - xy) / STEP
        return float(d[0]), float(d[1]), float(abs((yaw + np.pi / 2) % np.pi - np.pi / 2))

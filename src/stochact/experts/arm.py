"""Scripted stochastic demonstrators for the arm tasks (Reach, PushPen, PickPlace).

Each is Markov in the simulator state: `action_distribution()` is a pure function of the env's state
and lists every joint action with its probability. Choices that must persist (which side of a block
to pass) are read back from the state (where the tool now is), never kept in the expert.
"""

from __future__ import annotations

import numpy as np

from stochact.envs.arm.base import FINGER_CLOSED
from stochact.experts.base import Expert

Move = tuple[int, int, int]


def _joint(moves: dict[Move, float], gripper: int) -> dict[tuple, float]:
    """{(dx, dy, dz): p} with dx in {-1, 0, 1} -> {(ix, iy, iz, gripper): p} in MultiDiscrete indices."""
    return {(dx + 1, dy + 1, dz + 1, gripper): p for (dx, dy, dz), p in moves.items()}


def _toward(delta: np.ndarray, deadband: float = 0.5) -> np.ndarray:
    """Per-axis unit step towards `delta` (grid steps); 0 once within `deadband`."""
    return np.where(np.abs(delta) < deadband, 0, np.sign(delta)).astype(int)


class ReachExpert(Expert):
    """Goes diagonally towards the target; at a block's corner passes right, down or over it.

    At a corner the diagonal step is blocked but either single-axis step is free: the expert takes
    the x step ("down" in the image), the y step ("right") or a lift ("over") with probabilities
    `P_DOWN`, `P_RIGHT`, `P_OVER`. Afterwards the choice is implied by the state: beside a face only
    one axis is free; lifted above working height below the block tops, it keeps rising.
    Mixing the x and y marginals gives the diagonal step into the corner, which the physics reports
    as a touch.
    """

    P_DOWN, P_RIGHT, P_OVER = 0.45, 0.45, 0.1
    MARGIN = 0.3
    """Grid steps added around the expanded blocks in the free-path test: larger than the reset
    jitter (0.15), smaller than the 0.5 clearance of grid positions, so decisions never flip."""
    CLEARANCE = 0.25
    """Grid steps the tool's bottom must stay above a block top to pass over it."""

    def action_distribution(self) -> dict[tuple, float]:
        boxes, target, top, p = self.env.grid_layout()
        return _joint(self._moves(p, target, boxes, top), gripper=1)

    def _free(self, p: np.ndarray, d: Move, boxes: np.ndarray, top: float) -> bool:
        """Whether the tool's move from grid position p by d keeps clear of every block."""
        d = np.asarray(d, dtype=np.float64)
        low_z = min(p[2], p[2] + d[2])
        if low_z >= top + self.CLEARANCE:
            return True
        for q in (p + d / 2, p + d):  # midpoint and end of the straight move
            inside = (
                (boxes[:, 0] - self.MARGIN <= q[0]) & (q[0] <= boxes[:, 1] + self.MARGIN)
                & (boxes[:, 2] - self.MARGIN <= q[1]) & (q[1] <= boxes[:, 3] + self.MARGIN)
            )
            if inside.any():
                return False
        return True

    def _moves(self, p: np.ndarray, target: np.ndarray, boxes: np.ndarray, top: float) -> dict[Move, float]:
        sx, sy = _toward(target[:2] - p[:2])
        z = p[2]
        clear_z = np.ceil(top + self.CLEARANCE)
        if z >= clear_z:
            # Above every block: glide so as to arrive at working height over the target.
            steps_left = np.max(np.abs(np.round(target[:2] - p[:2])))
            dz = -1 if z > 0 and steps_left <= z and self._free(p, (sx, sy, -1), boxes, top) else 0
            return {(sx, sy, dz): 1.0}
        elevated = z > 0.5
        home_dz = -1 if elevated else (1 if z < -0.5 else 0)
        if sx == 0 and sy == 0:
            return {(0, 0, home_dz): 1.0}
        if self._free(p, (sx, sy, 0), boxes, top):
            dz = home_dz if self._free(p, (sx, sy, home_dz), boxes, top) else 0
            return {(sx, sy, dz): 1.0}
        if elevated:
            return {(0, 0, 1): 1.0}  # going over: keep rising until clear of the block tops
        free_x = sx != 0 and self._free(p, (sx, 0, 0), boxes, top)
        free_y = sy != 0 and self._free(p, (0, sy, 0), boxes, top)
        if free_x and free_y:  # a corner: the demonstrators' decision point
            return {(sx, 0, 0): self.P_DOWN, (0, sy, 0): self.P_RIGHT, (0, 0, 1): self.P_OVER}
        if free_x:
            return {(sx, 0, 0): 1.0}
        if free_y:
            return {(0, sy, 0): 1.0}
        return {(0, 0, 1): 1.0}


class PushPenExpert(Expert):
    """Pushes with the open fork near one tip; at every pushing step may go to the other tip.

    While pushing with the tool's centre 2 cm from the pen's middle, the demonstrator pushes forward
    with the fork open (probability `P_FORWARD`) or backs off with the fingers closing and moves to
    the same spot near the other tip (1 - `P_FORWARD`): along the approach line towards -x, or lifted
    1 cm towards +x, so the direction of travel is readable from the tool's height. There it lowers,
    opens the fork and pushes again. Once touching the pen it pushes straight on with whatever grip
    it has: mixing the choices dimension by dimension pushes with the closed tool 1-2 cm off the
    pen's middle, which turns the pen towards parallel to the motion (physics, not a rule).
    """

    P_FORWARD = 0.85
    CONTACT_DV = -1.8
    """Grid steps behind the pen's centre beyond which the tool is touching it (contact at -1.2)."""
    APPROACH_DV = -3.2
    """Behind this the tool first steps forward onto the approach line."""
    PUSH_DU = 1.5
    """|du| from which the tool is at a push point near a tip (push points are at +-2)."""

    def action_distribution(self) -> dict[tuple, float]:
        env = self.env
        du, dv, _ = env.pen_relative_grid()
        closed = env.gripper_closed
        push_open, push_closed = (1, 2, 1, 0), (1, 2, 1, 1)
        if env.grid[2] >= 1:  # lifted: travelling towards the +x push point
            return {(2, 1, 1, 1): 1.0} if du < self.PUSH_DU else {(1, 1, 0, 1): 1.0}
        if dv > self.CONTACT_DV:
            if closed:
                return {push_closed: 1.0}
            if abs(du) < self.PUSH_DU:  # off a push point: slide back out to it while pushing
                return {(2 if du >= -0.5 else 0, 2, 1, 0): 1.0}
            # decision: push on, or back off towards the other tip (-x level, +x lifted)
            back_off = (0, 0, 1, 1) if du > 0 else (2, 0, 2, 1)
            return {push_open: self.P_FORWARD, back_off: 1.0 - self.P_FORWARD}
        if dv > self.APPROACH_DV:
            if not closed:
                return {push_open: 1.0}
            if abs(du) < self.PUSH_DU or du >= self.PUSH_DU + 1:
                return {(0, 1, 1, 1): 1.0}  # travel towards -x with the fingers closed
            return {push_open: 1.0}  # at a push point: open the fork and close in
        return {push_closed if closed else push_open: 1.0}


class PickPlaceExpert(Expert):
    """Lowers over the cuboid, grasps, carries it over the "O", lowers it and lets go.

    Two steps are stochastic, as in the paper's demonstrations: at the bottom beside the cuboid it
    closes or (`P_PICK_OVERSHOOT`) slides one step past it first; holding the cuboid on the table
    inside the "O" it opens or (`P_PLACE_OVERSHOOT`) slides it one step past, diagonally, first.
    Each overshoot is corrected at the next step (the overshoot spot is readable from the state).
    Sampled dimension by dimension, the choices close the fingers while sliding past the cuboid or
    let it go while sliding it (it is left outside the hollow: "misplaced").
    """

    P_PICK_OVERSHOOT = 0.5
    P_PLACE_OVERSHOOT = 0.6
    """How often the cuboid is slid past the target before letting go; sampled independently, the
    release then often comes with the slide, and the slowly opening fingers drag it out of the "O"."""
    BOTTOM = -4
    """Grid height (from the 4.3 cm travel height) at which the fingertips are 3 mm above the table."""

    def action_distribution(self) -> dict[tuple, float]:
        env = self.env
        to_cube, to_target, _, holding = env.grid_state()
        z = int(env.grid[2])
        closed = env.gripper_closed
        if holding and closed:
            return self._carry(to_target, z)
        if not closed and np.all(np.abs(to_cube - to_target) < 0.5):
            return {(1, 1, 2, 0): 1.0}  # released over the target: lift clear of it
        if closed:
            if env.finger_travel < 0.9 * FINGER_CLOSED:
                return {(1, 1, 1, 1): 1.0}  # fingers still closing: wait for the grip
            return {(1, 1, 1, 0): 1.0}  # closed on nothing: open again
        return self._pick(to_cube, z)

    def _pick(self, to_cube: np.ndarray, z: int) -> dict[tuple, float]:
        dx, dy = _toward(to_cube)
        if dx == 0 and dy == 0:
            if z > self.BOTTOM:
                return {(1, 1, 0, 0): 1.0}
            return {(1, 1, 1, 1): 1.0 - self.P_PICK_OVERSHOOT, (1, 2, 1, 0): self.P_PICK_OVERSHOOT}
        if dx == 0 and round(to_cube[1]) == -1 and z <= self.BOTTOM + 1:
            return {(1, 0, 1, 0): 1.0}  # one step past the cuboid: step back
        if z < 0:
            return {(1, 1, 2, 0): 1.0}
        return {(dx + 1, dy + 1, 1, 0): 1.0}

    def _carry(self, to_target: np.ndarray, z: int) -> dict[tuple, float]:
        dx, dy = _toward(to_target)
        if dx == 0 and dy == 0:
            if z > self.BOTTOM:
                return {(1, 1, 0, 1): 1.0}
            return {(1, 1, 1, 0): 1.0 - self.P_PLACE_OVERSHOOT, (2, 2, 1, 1): self.P_PLACE_OVERSHOOT}
        if round(to_target[0]) == -1 and round(to_target[1]) == -1 and z <= self.BOTTOM:
            return {(0, 0, 1, 1): 1.0}  # one step past, diagonally: back
        if z < 0:
            return {(1, 1, 2, 1): 1.0}
        return {(dx + 1, dy + 1, 1, 1): 1.0}

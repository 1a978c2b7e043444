"""Demonstrators for two Gymnasium-Robotics tasks nobody here wrote: FetchPickAndPlace and FetchPush.

Both read the simulator (grip site, block, goal, finger joints, grip velocity) through the env's own
`_utils`, never only the observation, and `sample(n)` reads it without changing it. PickAndPlace is
Markov in that state: `sample(n)` is n independent draws of the next action given the state now. Push
also keeps a per-episode route, as the car demonstrators keep a style: `sample(n)` draws a fresh
demonstrator (route) per row, the spread across demonstrations.

The Fetch action is a mocap step: xyz in [-1, 1] moves the target by up to 5 cm (the grip follows
about 3.2 cm a step at full deflection), the fourth entry opens (> 0) or closes the fingers.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium
import numpy as np

from stochact.experts.base import Expert

_FINGER_JOINTS = ("robot0:l_gripper_finger_joint", "robot0:r_gripper_finger_joint")


@dataclass(frozen=True)
class FetchState:
    """What a demonstrator reads off the simulator, in metres (world frame)."""

    grip: np.ndarray
    """(3,) the grip site between the fingertips' pads."""
    grip_velocity: np.ndarray
    """(3,) m/s."""
    block: np.ndarray
    """(3,) the block's centre."""
    block_velocity: np.ndarray
    """(3,) m/s."""
    goal: np.ndarray
    """(3,) where the block's centre must end up (within 5 cm)."""
    finger_width: float
    """Sum of the two finger joints: 0 closed, about 0.1 wide open, about 0.05 around the block."""
    table_height: float
    """The block's centre height when it rests on the table."""


def read_state(env: gymnasium.Env) -> FetchState:
    """The Fetch env's state, read without stepping or changing it."""
    model, data, utils = env.model, env.data, env._utils
    return FetchState(
        grip=utils.get_site_xpos(model, data, "robot0:grip").copy(),
        grip_velocity=utils.get_site_xvelp(model, data, "robot0:grip").copy(),
        block=utils.get_site_xpos(model, data, "object0").copy(),
        block_velocity=utils.get_site_xvelp(model, data, "object0").copy(),
        goal=np.array(env.goal, dtype=np.float64),
        finger_width=float(sum(utils.get_joint_qpos(model, data, name)[0] for name in _FINGER_JOINTS)),
        table_height=float(env.height_offset),
    )


def _check_count(n: int) -> None:
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"sample(n) needs a whole number of draws n >= 1, got {n!r}")


class PickAndPlaceExpert(Expert):
    """A person on a keyboard: one arrow key at a time, tapped (0.3) near the target or held (1) far from it.

    Each step presses one key, chosen uniformly among the axes that still need moving, so the order
    differs between demonstrations and no two axes ever move together; the gripper key is always held
    (open while approaching, closed from the grasp on). It lines up 7 cm above the block, descends
    onto it, closes, lifts the block 3 cm clear of the table, carries it to the goal (which may be up
    to 45 cm in the air) and holds it there.

    Every order of the allowed keys is safe: the block is approached from above only once lined up and
    carried sideways only once lifted, so the axes that may move together never collide. The
    per-dimension marginals therefore give diagonal moves and idle steps, which cost time but no
    physical failure: by default this task has no harmful combination of its modes.

    `OVERSHOOT` adds the paper's harmful combination: lined up at the block with the fingers open, the person sometimes holds
    the x key a moment too long instead of pressing the gripper key, slides the open fingers past the block
    (they straddle it across y, so it stays put) and slides back at the next step. Drawn dimension by
    dimension, the two choices close the fingers while sliding past, on nothing.
    """

    COARSE = 0.02
    """|error| (m) above which a key is held (1, ~3.2 cm a step); below it the key is tapped (0.3, ~0.9 cm)."""
    FINE = 0.3
    TOLERANCE = 0.006
    """|error| (m) under which an axis needs no moving while lining up with the block."""
    CARRY_TOLERANCE = 0.012
    """The same while carrying: the goal counts within 5 cm of the block's centre."""
    HOVER = 0.07
    """Height (m) above the block's centre to line up at: the open fingertips 2.6 cm above its top."""
    LIFT = 0.03
    """Height (m) the block is lifted off the table before it moves sideways."""
    OPEN_WIDTH = 0.07
    """Finger width (m) above which the fingers pass either side of the 5 cm block."""
    HELD_WIDTH = 0.03
    """Finger width (m) below which closed fingers hold nothing (around the block they stay near 0.048)."""
    GRASP_TOLERANCE = 0.01
    """|height error| (m) at the block within which the fingers close."""
    HELD_OFFSET = 0.02
    """How far (m, per axis) the block's centre may be from the grip site while held."""
    OVERSHOOT = 0.0
    """P(slide past the block along +x instead of closing on it), at each grasp; 0: never. `bench_external.py
    --pick-overshoot` sets it."""
    SLIDE_BACK = 0.045
    """|x offset| (m) from the block, at grasp height with the fingers open, up to which a slide past is undone
    at that height rather than by lining up again from above."""

    def sample(self, n: int) -> np.ndarray:
        _check_count(n)
        s = read_state(self.env)
        target, gripper, tolerance = self._plan(s)
        keys = np.where(np.abs(target) > self.COARSE, 1.0, self.FINE) * np.sign(target)
        moving = np.flatnonzero(np.abs(target) > tolerance)
        actions = np.zeros((n, 4), dtype=self.env.action_space.dtype)
        actions[:, 3] = gripper
        if len(moving):
            axes = self.np_random.choice(moving, size=n)
            actions[np.arange(n), axes] = keys[axes]
        elif gripper < 0 and self.OVERSHOOT > 0 and s.finger_width > self.OPEN_WIDTH:  # at the block, about to close
            past = self.np_random.random(n) < self.OVERSHOOT
            actions[past] = (1.0, 0.0, 0.0, 1.0)
        return actions

    def _plan(self, s: FetchState) -> tuple[np.ndarray, float, float]:
        """(grip displacement still wanted (3,), gripper key, per-axis tolerance) in state `s`."""
        offset = s.block - s.grip
        held = self.HELD_WIDTH < s.finger_width < self.OPEN_WIDTH and np.all(np.abs(offset) < self.HELD_OFFSET)
        if held:
            to_goal = s.goal - s.block
            if np.any(np.abs(to_goal[:2]) > self.CARRY_TOLERANCE):  # still to travel: not below the lift height
                carry_height = max(s.goal[2], s.table_height + self.LIFT)
                to_goal[2] = carry_height - s.block[2]
                if s.block[2] < carry_height - self.CARRY_TOLERANCE:
                    to_goal[:2] = 0.0  # lift clear first
            return to_goal, -1.0, self.CARRY_TOLERANCE
        lined_up = np.all(np.abs(offset[:2]) < self.TOLERANCE)
        if lined_up and abs(offset[2]) < self.GRASP_TOLERANCE:
            return np.zeros(3), -1.0, self.TOLERANCE  # at the block: close on it
        open_ = s.finger_width > self.OPEN_WIDTH
        slid_past = abs(offset[1]) < self.TOLERANCE and abs(offset[0]) < self.SLIDE_BACK
        if self.OVERSHOOT > 0 and open_ and slid_past and abs(offset[2]) < self.GRASP_TOLERANCE:
            return np.array([offset[0], 0.0, 0.0]), 1.0, self.TOLERANCE
        descend = lined_up and open_
        return offset + [0.0, 0.0, 0.0 if descend else self.HOVER], 1.0, self.TOLERANCE


PUSH_MODES = ("over", "left", "right")
"""The routes to the block's far side: above it, or round it at push height on its left or its right."""


@dataclass(frozen=True)
class BlockFrame:
    """The grip in the frame of the push: u from the block towards the goal, v to its left."""

    rest: np.ndarray
    """(2,) where the block will come to rest if let go now (it glides on after a push)."""
    u: np.ndarray
    v: np.ndarray
    along: float
    """Grip position along u from the block's centre (m); < 0 behind the block."""
    across: float
    """Grip position along v (m)."""
    to_goal: float
    """Resting place to goal, in the table plane (m)."""


GLIDE_TIME = 0.045
"""Seconds of its current velocity a pushed block glides on once the fingers stop (measured: about
2.5 cm from 0.6 m/s on the Fetch table)."""


def block_frame(s: FetchState) -> BlockFrame:
    """The grip relative to the block and the way it must be pushed, in state `s`."""
    rest = s.block[:2] + GLIDE_TIME * s.block_velocity[:2]
    to_goal = s.goal[:2] - rest
    distance = float(np.linalg.norm(to_goal))
    u = to_goal / distance if distance > 1e-9 else np.array([1.0, 0.0])
    v = np.array([-u[1], u[0]])
    r = s.grip[:2] - s.block[:2]
    return BlockFrame(rest, u, v, float(r @ u), float(r @ v), distance)


def _segment_distance(start: np.ndarray, end: np.ndarray, point: np.ndarray) -> float:
    """Distance from `point` to the segment start-end (all (2,))."""
    d = end - start
    t = np.clip((point - start) @ d / max(d @ d, 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(start + t * d - point))


class PushExpert(Expert):
    """A person on a joystick: smooth proportional moves that saturate, along curved paths.

    It lines the closed fingers up behind the block (on the far side from the goal) and pushes it to
    the goal. Each demonstration picks its way there once, in `reset()`, and keeps it (`mode`), as
    each operator has a habit (`ROUTE_PROBABILITIES`): "over" climbs to travel height, goes straight
    across above the block and comes down only once above the spot behind it; "left"/"right" stay at
    push height and pass the block wide on that side, following a point ahead on a circle round it.

    While the block is in the way the routes disagree at every step: "over" climbs and heads straight
    at the block while going round holds push height and swerves (once the way at push height is
    clear both sides go straight to the spot behind it, and "over", still high, differs in z). Only
    the last steps onto that spot and the push itself are shared. `sample(n)` draws a fresh
    demonstrator per row, the spread across demonstrations, so it is a three-way mixture; drawn
    dimension by dimension it holds the fingers at the block's height while heading at it, and they
    shove the block away from the goal, again on every try, as the grip stays on the goal side.

    Each demonstrator also has its own gain and largest deflection; the stick jitter is fresh each step.
    """

    ROUTE_PROBABILITIES = (0.25, 0.375, 0.375)
    """P(over, left, right): how often a demonstration takes each of `PUSH_MODES`. With a quarter going
    over, the routes' mixed z holds the grip about 1.3 cm above push height: fingers level with the block."""
    PUSH_Z = 0.42
    """Grip height (m) for pushing: fingertips 2 mm above the table, pads against the block's lower half."""
    TRAVEL_Z = 0.49
    """Grip height (m) for passing over the block: fingertips 2 cm above its top."""
    CLEAR_Z = 0.475
    """Grip height (m) above which the fingertips clear the block's top."""
    LIFTED = 0.012
    """Above PUSH_Z + LIFTED (m) the grip has left push height."""
    CLIMB_SPEED = 0.15
    """Vertical speed (m/s) from which the grip counts as rising."""
    KEEP_OUT = 0.055
    """The fingers' centre stays this far (m, in the table plane) from the block's centre when passing
    at push height: the block's half-diagonal 3.5 cm, the fingers' half-width 1.6 cm, 0.4 cm to spare."""
    ROUND_RADIUS = 0.1
    """Radius (m) of the circle the grip follows round the block: wide, 4.5 cm outside KEEP_OUT."""
    ROUND_LEAD = np.deg2rad(70.0)
    """How far ahead on that circle (rad) the grip aims: the carrot that makes the path curve (its
    chord passes 8 cm from the block's centre)."""
    BEHIND = 0.065
    """Where (m behind the block's centre) the grip lines up before pushing."""
    DOCKED = 0.02
    """Distance (m, in the table plane) from the spot behind the block within which "over" comes down."""
    CONTACT = 0.04
    """Grip distance (m) behind the block's centre when pushing: pads on the block's face."""
    ALIGNED = 0.025
    """|across| (m) within which a grip behind the block pushes; wider, it lines up again (the pads
    hold the block up to about 3.5 cm off centre)."""
    PUSH_GAIN = 0.6
    """The push closes this fraction of the block's remaining way per unit GAIN: gentler near the goal."""
    DONE = 0.02
    """Block within this (m) of the goal: stop pushing (success counts within 5 cm; it slides on a little)."""
    GAIN = 25.0
    """Stick deflection per metre of error (full deflection from 4 cm)."""
    GAIN_SPREAD = 0.25
    """Each demonstrator's gain is GAIN times U(1 - spread, 1 + spread)."""
    MAX_DEFLECTION = (0.8, 1.0)
    """Each demonstrator's largest deflection in the table plane, uniform."""
    JITTER = 0.03
    """Std of the independent per-axis stick noise."""
    SPLIT_DISTANCE = 0.0
    """Grip distance (m) from the block's centre down to which every route drives straight at a block in the way,
    so that the routes part only next to it, as the paper's Reach modes part at the obstacle (0: they part where
    the grip starts). `bench_external.py --push-split` sets it (measured at 9 cm, it moved no head apart:
    docs/results/README.md, "Third-party tasks")."""

    def __init__(self, env: gymnasium.Env, seed: int | None = None):
        super().__init__(env, seed)
        self._episode = self._draw_demonstrators(1)

    @property
    def mode(self) -> str:
        """This episode's route, one of `PUSH_MODES`."""
        return PUSH_MODES[self._episode[0][0]]

    def phase(self) -> str:
        """What the current state calls for: "push", "hold" (the block is at the goal) or "approach"."""
        s = read_state(self.env)
        return self._phase(s, block_frame(s))

    def reset(self) -> None:
        self._episode = self._draw_demonstrators(1)

    def act(self) -> np.ndarray:
        return self._drive(*self._episode)[0]

    def sample(self, n: int) -> np.ndarray:
        _check_count(n)
        return self._drive(*self._draw_demonstrators(n))

    def _draw_demonstrators(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(route index into PUSH_MODES, gain, largest deflection), each (n,)."""
        routes = self.np_random.choice(len(PUSH_MODES), size=n, p=self.ROUTE_PROBABILITIES)
        gain = self.GAIN * self.np_random.uniform(1 - self.GAIN_SPREAD, 1 + self.GAIN_SPREAD, size=n)
        cap = self.np_random.uniform(*self.MAX_DEFLECTION, size=n)
        return routes, gain, cap

    def _drive(self, routes: np.ndarray, gain: np.ndarray, cap: np.ndarray) -> np.ndarray:
        """Stick deflections (n, 4) of n demonstrators in the current state."""
        s = read_state(self.env)
        f = block_frame(s)
        phase = self._phase(s, f)
        commands = [self._command(s, f, phase, route) for route in PUSH_MODES]
        xy, z, scale = (np.array([c[k] for c in commands])[routes] for k in range(3))
        return self._deflect(xy, z, scale, gain, cap)

    def _phase(self, s: FetchState, f: BlockFrame) -> str:
        if f.to_goal < self.DONE:
            return "hold"
        at_push_height = s.grip[2] < self.PUSH_Z + self.LIFTED and s.grip_velocity[2] < self.CLIMB_SPEED
        lined_up = -self.BEHIND - 0.02 < f.along < -0.02 and abs(f.across) < self.ALIGNED
        return "push" if at_push_height and lined_up else "approach"

    def _behind(self, s: FetchState, f: BlockFrame) -> np.ndarray:
        return s.block[:2] - self.BEHIND * f.u

    def _blocked(self, s: FetchState, f: BlockFrame) -> bool:
        """Whether the straight line at push height to the spot behind the block runs into the block."""
        closest = _segment_distance(s.grip[:2], self._behind(s, f), s.block[:2])
        return closest < min(self.KEEP_OUT, np.hypot(f.along, f.across) - 1e-4)

    def _command(self, s: FetchState, f: BlockFrame, phase: str, route: str) -> tuple[np.ndarray, float, float]:
        """(xy error (2,) m, z error m, xy scale in [0, 1]) that the stick follows in `phase` on `route`."""
        to_push_height = self.PUSH_Z - s.grip[2]
        if phase == "hold":
            return np.zeros(2), to_push_height, 1.0
        if phase == "push":
            # On towards the goal, slowing as the block nears it; sideways corrections weigh double, so
            # a block drifting off the pads is steered back rather than lost.
            forward = self.PUSH_GAIN * f.to_goal - self.CONTACT - f.along
            return forward * f.u - 2.0 * f.across * f.v, to_push_height, 1.0
        to_behind = self._behind(s, f) - s.grip[:2]
        distance = float(np.hypot(f.along, f.across))
        at_push_height = s.grip[2] < self.PUSH_Z + self.LIFTED
        if distance > self.SPLIT_DISTANCE > 0 and at_push_height and self._blocked(s, f):
            # Overshoot the split point by 3 cm so that the grip reaches it moving, not creeping.
            heading = (s.block[:2] - s.grip[:2]) / distance
            return (distance - self.SPLIT_DISTANCE + 0.03) * heading, to_push_height, 1.0
        if route == "over":
            if np.linalg.norm(to_behind) < self.DOCKED:
                return to_behind, to_push_height, 1.0
            # Close in on the block no faster than the fingertips rise above its top.
            headroom = self.CLEAR_Z - s.grip[2]
            scale = 1.0
            if headroom > 0 and (distance < self.KEEP_OUT or self._blocked(s, f)):
                scale = float(np.clip((distance - self.CONTACT) / headroom, 0.0, 1.0))
            return to_behind, self.TRAVEL_Z - s.grip[2], scale
        if not self._blocked(s, f):
            return to_behind, to_push_height, 1.0
        side = 1.0 if route == "left" else -1.0
        aim = np.arctan2(f.across, f.along) + side * self.ROUND_LEAD
        carrot = s.block[:2] + self.ROUND_RADIUS * (np.cos(aim) * f.u + np.sin(aim) * f.v)
        return carrot - s.grip[:2], to_push_height, 1.0

    def _deflect(
        self, xy: np.ndarray, z: np.ndarray, scale: np.ndarray, gain: np.ndarray, cap: np.ndarray
    ) -> np.ndarray:
        """Deflections (n, 4) from errors xy (n, 2), z (n,), xy scales (n,), gains (n,) and caps (n,)."""
        n = len(xy)
        planar = gain[:, None] * xy
        norm = np.linalg.norm(planar, axis=1)
        planar *= (np.minimum(norm, cap) / np.maximum(norm, 1e-12) * scale)[:, None]
        actions = np.zeros((n, 4))
        actions[:, :2] = planar
        actions[:, 2] = np.clip(gain * z, -1.0, 1.0)
        actions[:, :3] += self.np_random.normal(0.0, self.JITTER, size=(n, 3))
        return np.clip(actions, -1.0, 1.0).astype(self.env.action_space.dtype)


def way_past(s: FetchState) -> str:
    """The route (of `PUSH_MODES`) by which a grip level with the block's centre is getting past it:
    "over" if its fingertips clear the block's top, else the side it is on."""
    if s.grip[2] > PushExpert.CLEAR_Z:
        return "over"
    return "left" if block_frame(s).across > 0 else "right"

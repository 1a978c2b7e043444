"""Operator input behind one small interface: a game controller, the keyboard, or a script (tests).

Every source turns one frame of pygame events into `Controls` -- device-independent analog values plus
episode commands -- and `mapper_for(env)` turns `Controls` into the task's action. The arm is steered
by the picture: a move is read in the window's frame (right, up) and turned into the world axes the top
camera shows there. The mappings are documented in docs/teleop.md.
"""

from __future__ import annotations

import abc
import dataclasses
import enum
from collections.abc import Iterable, Sequence

import gymnasium
import numpy as np
import pygame
from gymnasium import spaces

from stochact.teleop import InputError


class Command(enum.Enum):
    """Episode controls."""

    START_FINISH = "start/finish"  # start an episode; during one, end and save it; after one, save it
    DISCARD = "discard"  # throw the current take away
    REDO = "redo"  # throw it away and retake the same episode (same seed)
    EMERGENCY_STOP = "emergency stop"  # stop a real arm now (queued moves dropped) and throw the take away
    QUIT = "quit"


@dataclasses.dataclass(frozen=True)
class Controls:
    """One frame of operator input. Analog values are already normalised; dead zones come later."""

    left_trigger: float = 0.0
    """[0, 1]: the car's left PWM."""
    right_trigger: float = 0.0
    """[0, 1]: the car's right PWM."""
    move: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """[-1, 1] each: the arm's tool direction as seen in the picture: right, up, and z (off the table)."""
    toggle_gripper: bool = False
    """Pressed this frame (an edge, not a level)."""
    commands: tuple[Command, ...] = ()


class InputSource(abc.ABC):
    """Where `Controls` come from, one frame at a time."""

    name: str
    help: dict[str, tuple[str, ...]] = {}
    """Lines the window shows between takes, per task kind ("arm", "car") and for the "episode" keys."""

    @abc.abstractmethod
    def read(self, events: Sequence[pygame.event.Event]) -> Controls:
        """This frame's controls, given the pygame events that arrived since the last frame."""

    def close(self) -> None:
        """Release the device."""


class ScriptedInput(InputSource):
    """Plays back a list of frames, one per call; then asks to quit. Drives headless sessions in tests."""

    name = "scripted"

    def __init__(self, frames: Iterable[Controls]):
        self._frames = iter(frames)

    def read(self, events: Sequence[pygame.event.Event]) -> Controls:
        return next(self._frames, Controls(commands=(Command.QUIT,)))


def _unit(value: float) -> float:
    return float(np.clip(value, 0.0, 1.0))


_KEY_COMMANDS = {
    pygame.K_RETURN: Command.START_FINISH,
    pygame.K_KP_ENTER: Command.START_FINISH,
    pygame.K_BACKSPACE: Command.DISCARD,
    pygame.K_r: Command.REDO,
    pygame.K_x: Command.EMERGENCY_STOP,
    pygame.K_ESCAPE: Command.QUIT,
}


@dataclasses.dataclass
class KeyboardCar:
    """Keyboard stand-in for the two triggers: a throttle, a steering key per side, and a trim.

    Up drives both motors at the throttle; Left/Right slows the inner motor to `turn_ratio` of it;
    trim shifts duty from one motor to the other, to cancel the car's motor mismatch.
    """

    throttle: float = 0.5
    """Duty while Up is held (adjusted with -/=)."""
    trim: float = 0.0
    """Added to the left duty and taken from the right (adjusted with [ and ])."""
    turn_ratio: float = 0.4
    throttle_step: float = 0.05
    trim_step: float = 0.01

    def triggers(self, keys) -> tuple[float, float]:
        if not keys[pygame.K_UP]:
            return 0.0, 0.0
        left = right = self.throttle
        if keys[pygame.K_LEFT]:
            left *= self.turn_ratio
        if keys[pygame.K_RIGHT]:
            right *= self.turn_ratio
        return _unit(left + self.trim), _unit(right - self.trim)

    def key_down(self, key: int) -> None:
        steps = {pygame.K_MINUS: -self.throttle_step, pygame.K_EQUALS: self.throttle_step}
        trims = {pygame.K_LEFTBRACKET: -self.trim_step, pygame.K_RIGHTBRACKET: self.trim_step}
        self.throttle = float(np.clip(self.throttle + steps.get(key, 0.0), 0.0, 1.0))
        self.trim = float(np.clip(self.trim + trims.get(key, 0.0), -0.5, 0.5))


class KeyboardInput(InputSource):
    """Arrows move the arm's tool across the picture (or drive the car), W/S move z, Space toggles the gripper."""

    name = "keyboard"
    help = {
        "arm": ("Arrows: move the tool in the picture", "W / S: raise / lower it", "Space: close / open the gripper"),
        "car": ("Up: drive   Left / Right: turn that way", "- / =: throttle   [ / ]: trim"),
        "episode": ("Enter: start / save   Backspace: discard", "R: redo the same episode   Esc: quit", "X: emergency stop (a real arm)"),
    }

    def __init__(self, car: KeyboardCar | None = None, key_state=pygame.key.get_pressed):
        self.car = car or KeyboardCar()
        self._key_state = key_state  # injectable, so tests can hold keys without a keyboard

    def read(self, events: Sequence[pygame.event.Event]) -> Controls:
        commands, toggle = [], False
        for event in events:
            if event.type != pygame.KEYDOWN:
                continue
            if event.key in _KEY_COMMANDS:
                commands.append(_KEY_COMMANDS[event.key])
            toggle |= event.key == pygame.K_SPACE
            self.car.key_down(event.key)
        keys = self._key_state()
        left, right = self.car.triggers(keys)
        move = tuple(float(keys[plus]) - float(keys[minus]) for plus, minus in
                     ((pygame.K_RIGHT, pygame.K_LEFT), (pygame.K_UP, pygame.K_DOWN), (pygame.K_w, pygame.K_s)))
        return Controls(left, right, move, toggle, tuple(commands))


@dataclasses.dataclass(frozen=True)
class GamepadLayout:
    """Axis and button numbers of an Xbox 360 controller as SDL numbers them on Linux (xpad driver).

    Other drivers number them differently (Windows/XInput puts the triggers on axes 4 and 5):
    pass your own layout; `python -m pygame.examples.joystick` shows the numbers.
    """

    stick_x: int = 0
    stick_y: int = 1
    left_trigger: int = 2
    right_stick_y: int = 4
    right_trigger: int = 5
    button_a: int = 0  # gripper
    button_b: int = 1  # discard
    button_x: int = 2  # emergency stop
    button_y: int = 3  # redo
    bumper_left: int = 4  # z down
    bumper_right: int = 5  # z up
    button_back: int = 6  # quit
    button_start: int = 7  # start / finish


class GamepadInput(InputSource):
    """An Xbox 360-style controller: triggers for the car's motors, left stick and bumpers for the arm."""

    name = "gamepad"
    help = {
        "arm": ("Left stick: move the tool in the picture", "RB / LB or right stick: raise / lower it",
                "A: close / open the gripper"),
        "car": ("Left / right trigger: left / right motor",),
        "episode": ("Start: start / save   B: discard", "Y: redo the same episode   Back: quit", "X: emergency stop (a real arm)"),
    }

    def __init__(self, index: int = 0, layout: GamepadLayout = GamepadLayout(), joystick=None):
        """Opens controller `index`; or uses `joystick`, anything with pygame.joystick.Joystick's
        get_axis / get_button / get_instance_id (tests pass a stand-in)."""
        if joystick is None:
            pygame.joystick.init()
            count = pygame.joystick.get_count()
            if index >= count:
                raise InputError(
                    f"no game controller #{index} (pygame sees {count}); plug one in or use --input keyboard"
                )
            joystick = pygame.joystick.Joystick(index)
        self.joystick = joystick
        self.layout = layout
        # SDL reports a trigger as 0 (= half pressed) until it first moves; read it as released till then.
        self._trigger_live = [False, False]

    def _trigger(self, which: int, axis: int) -> float:
        raw = self.joystick.get_axis(axis)
        self._trigger_live[which] |= raw != 0.0
        return _unit((raw + 1.0) / 2.0) if self._trigger_live[which] else 0.0

    def read(self, events: Sequence[pygame.event.Event]) -> Controls:
        lay, js = self.layout, self.joystick
        buttons = {lay.button_start: Command.START_FINISH, lay.button_b: Command.DISCARD,
                   lay.button_y: Command.REDO, lay.button_x: Command.EMERGENCY_STOP, lay.button_back: Command.QUIT}
        commands, toggle = [], False
        for event in events:
            if event.type == pygame.JOYBUTTONDOWN and event.instance_id == js.get_instance_id():
                if event.button in buttons:
                    commands.append(buttons[event.button])
                toggle |= event.button == lay.button_a
        z = float(js.get_button(lay.bumper_right)) - float(js.get_button(lay.bumper_left))
        if z == 0.0:
            z = -js.get_axis(lay.right_stick_y)
        move = (js.get_axis(lay.stick_x), -js.get_axis(lay.stick_y), z)  # SDL's stick y axis points down
        return Controls(self._trigger(0, lay.left_trigger), self._trigger(1, lay.right_trigger),
                        move, toggle, tuple(commands))

    def close(self) -> None:
        self.joystick.quit()


INPUTS = {"gamepad": GamepadInput, "keyboard": KeyboardInput}


def make_input(name: str) -> InputSource:
    """The named live input device; InputError naming the known ones otherwise."""
    if name not in INPUTS:
        raise InputError(f"unknown input {name!r}; known inputs: {', '.join(INPUTS)}")
    return INPUTS[name]()


# ---------------------------------------------------------------------------------------- mapping
class CarMapper:
    """Triggers -> Box([0, 0], [1, 1]) action (left PWM, right PWM)."""

    kind = "car"

    def reset(self, observation) -> None:
        pass

    def __call__(self, controls: Controls) -> np.ndarray:
        return np.clip([controls.left_trigger, controls.right_trigger], 0.0, 1.0).astype(np.float32)

    def describe(self, action: np.ndarray) -> str:
        return f"PWM left {action[0]:.2f} right {action[1]:.2f}"


def picture_axes(env: gymnasium.Env, camera: str = "top") -> np.ndarray:
    """(2, 2) integer matrix whose columns are the world (x, y) grid directions that point right and up
    in a reset arm task's picture, read from its camera (the top camera looks straight down). A real arm's env
    carries them from its calibration (`picture_axes`), since no simulated camera knows where a webcam points."""
    calibrated = getattr(env.unwrapped, "picture_axes", None)
    if calibrated is not None:
        return np.asarray(calibrated, dtype=np.int64)
    axes = env.unwrapped.data.camera(camera).xmat.reshape(3, 3)[:2, :2]  # columns: the image's right, up
    return np.rint(axes).astype(np.int64)


class ArmMapper:
    """Move + gripper toggle -> MultiDiscrete([3, 3, 3, 2]): index 0/1/2 = -1/0/+1; gripper 0 open, 1 closed.

    The move is read in the picture (right, up, z) and turned into world x, y through `axes`
    (`picture_axes`), so the tool goes where the operator pushes on the screen.
    """

    kind = "arm"

    def __init__(self, axes: np.ndarray = np.eye(2, dtype=np.int64), dead_zone: float = 0.5):
        axes = np.asarray(axes)
        magnitude = np.abs(axes)
        if axes.shape != (2, 2) or not np.array_equal(magnitude @ magnitude.T, np.eye(2)):
            raise ValueError(f"axes must map the picture's right and up each onto +-x or +-y, got {axes.tolist()}")
        if not 0.0 <= dead_zone < 1.0:
            raise ValueError(f"dead_zone must be in [0, 1), got {dead_zone}")
        self.axes = axes.astype(np.int64)
        self.dead_zone = dead_zone
        self.gripper = 0

    def reset(self, observation) -> None:
        """A take starts with the gripper as the task left it (Reach and PushPen closed, PickPlace open),
        as the scripted demonstrations do."""
        self.gripper = int(observation["gripper"][0] > 0.5)

    def __call__(self, controls: Controls) -> np.ndarray:
        if controls.toggle_gripper:
            self.gripper = 1 - self.gripper
        move = np.asarray(controls.move, dtype=np.float64)
        steps = np.where(move > self.dead_zone, 1, np.where(move < -self.dead_zone, -1, 0))
        world = np.array([*(self.axes @ steps[:2]), steps[2]])
        return np.array([*(world + 1), self.gripper], dtype=np.int64)

    def describe(self, action: np.ndarray) -> str:
        """The action in the picture's words, e.g. `move up left, raise | gripper closed`."""
        right, up = self.axes.T @ (np.asarray(action[:2]) - 1)
        words = [{1: "up", -1: "down"}.get(int(up)), {1: "right", -1: "left"}.get(int(right)),
                 {1: "raise", -1: "lower"}.get(int(action[2]) - 1)]
        move = " ".join(w for w in words if w) or "hold"
        return f"move {move} | gripper {'closed' if action[3] else 'open'}"


def mapper_for(env: gymnasium.Env) -> CarMapper | ArmMapper:
    """The controls-to-action mapping for a reset task, from its action space (and, for the arm, its camera)."""
    action_space = env.action_space
    if isinstance(action_space, spaces.Box) and action_space.shape == (2,):
        return CarMapper()
    if isinstance(action_space, spaces.MultiDiscrete) and list(action_space.nvec) == [3, 3, 3, 2]:
        return ArmMapper(picture_axes(env))
    raise InputError(f"no teleop mapping for action space {action_space}; expected the car's or the arm's")

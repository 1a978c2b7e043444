"""A teleoperation session: a pygame window that steps a task at its control rate and records episodes.

`Recorder` is the episode state machine (idle -> recording -> ended -> idle) and owns the dataset
writer; `TeleopSession` adds the window, the input source and the pacing. Between takes the window
shows the input's controls over the picture. Each episode is written and
flushed the moment it is saved, so closing the window or Ctrl-C keeps every saved episode.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import gymnasium
import numpy as np
import pygame

from stochact.data.hdf5 import DemoWriter
from stochact.teleop.inputs import Command, InputSource, mapper_for
from stochact.teleop.window import open_display, prepare_display


class State(enum.Enum):
    IDLE = "ready"
    RECORDING = "recording"
    ENDED = "episode over"


class Recorder:
    """Episode controls over one env and one writer.

    Episode k is reset with seed `seed + k` (k counts saved and discarded takes); a redo retakes the
    same seed. When the task ends an episode it waits in ENDED for the operator to save or drop it.
    An env whose `info["is_success"]` is None (a real car cannot judge itself) has every saved
    episode recorded as a success: the operator saves the good ones and discards the rest.
    """

    def __init__(self, env: gymnasium.Env, writer: DemoWriter, seed: int = 0):
        self.env, self.writer = env, writer
        self.next_seed = seed
        self.state = State.IDLE
        self.saved = 0
        self.discarded = 0
        self.message = "Enter/Start: begin an episode"
        self.halted = False
        """After an emergency stop: the arm stands where it stopped until the operator starts the next take."""
        self._reset(seed)

    def _reset(self, seed: int) -> None:
        self.seed = seed
        self.obs, self.info = self.env.reset(seed=seed)
        self.observations: list[Any] = []
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []

    def handle(self, command: Command) -> None:
        if command is Command.START_FINISH:
            if self.state is State.IDLE:
                if self.halted:  # homing releases the stop, so it waits for the operator
                    self.halted = False
                    self._reset(self.seed)
                self.state = State.RECORDING
                self.message = "recording"
            elif self.actions:
                self._save()
            else:
                self.message = "nothing recorded yet"
        elif command is Command.DISCARD and self.state is not State.IDLE:
            self.discarded += 1
            self._next("discarded", self.seed + 1)
        elif command is Command.REDO and self.state is not State.IDLE:
            self.discarded += 1
            self._next("redo: same episode again", self.seed)
        elif command is Command.EMERGENCY_STOP:
            self._emergency_stop()

    def _emergency_stop(self) -> None:
        """Stop a real arm at once (its env's `emergency_stop`), throw the take away, and stay put: the reset that
        would home the arm waits for the operator's next Enter/Start."""
        stop = getattr(self.env.unwrapped, "emergency_stop", None)
        if stop is not None:
            stop()
        if self.state is not State.IDLE:
            self.discarded += 1
            self.seed += 1
        self.state = State.IDLE
        self.observations, self.actions, self.rewards = [], [], []
        self.halted = True
        self.message = "emergency stop: arm stopped, take discarded; Enter/Start homes it and begins a take"

    def step(self, action: np.ndarray) -> None:
        """One control step while recording; ignored otherwise."""
        if self.state is not State.RECORDING:
            return
        self.observations.append(self.obs)
        self.actions.append(np.asarray(action))
        self.obs, reward, terminated, truncated, self.info = self.env.step(action)
        self.rewards.append(float(reward))
        if terminated or truncated:
            self.state = State.ENDED
            outcome = "success" if self.success else self.info.get("failure") or "time up"
            self.message = f"{outcome}: Enter save, Backspace discard, R redo"

    @property
    def success(self) -> bool:
        judged = self.info.get("is_success")
        return True if judged is None else bool(judged)

    def _save(self) -> None:
        name = self.writer.add_episode(
            self.observations, np.stack(self.actions), self.rewards,
            seed=self.seed, mode=self.info.get("mode"), success=self.success, final_observation=self.obs,
        )
        self.saved += 1
        self._next(f"saved {name} ({len(self.actions)} steps, {'success' if self.success else 'failure'})",
                   self.seed + 1)

    def _next(self, message: str, seed: int) -> None:
        self.state = State.IDLE
        self.message = message
        self._reset(seed)

    def status(self) -> str:
        take = f"episode {self.saved + 1}" if self.state is State.IDLE else f"step {len(self.actions)}"
        return f"[{self.state.value}] saved {self.saved} | discarded {self.discarded} | {take} | {self.message}"


@dataclasses.dataclass
class TeleopConfig:
    """How a session runs. Defaults are a live operator at the task's 5 Hz."""

    seed: int = 0
    """Reset seed of the first episode."""
    realtime: bool = True
    """Pace the loop at the task's rate (1 / env.dt). False runs frames back to back (tests, or an env
    that paces itself, like the car over the link)."""
    max_picture: tuple[int, int] = (1200, 640)
    """(width, height) px the task's picture is scaled to fit, keeping its aspect ratio."""
    max_episodes: int | None = None
    """Stop once this many episodes are saved (None: until the operator quits)."""

    def __post_init__(self) -> None:
        if min(self.max_picture) < 100:
            raise ValueError(f"max_picture must be at least 100 x 100 px, got {self.max_picture}")
        if self.max_episodes is not None and self.max_episodes < 1:
            raise ValueError(f"max_episodes must be >= 1 or None, got {self.max_episodes}")


class TeleopSession:
    """Window + input + recorder. `run()` returns the number of episodes saved."""

    LINE_HEIGHT = 22
    STATUS_LINES = 2

    def __init__(self, env: gymnasium.Env, source: InputSource, writer: DemoWriter,
                 config: TeleopConfig = TeleopConfig()):
        self.env, self.source, self.config = env, source, config
        self.recorder = Recorder(env, writer, seed=config.seed)
        self.mapper = mapper_for(env)
        self.fps = 1.0 / float(env.unwrapped.dt)
        self.frames = 0
        self.action: np.ndarray | None = None  # the latest mapped action, shown on the status line

    def run(self) -> int:
        prepare_display()  # MuJoCo already renders here: this sets up SDL beside it
        open_display()
        pygame.font.init()
        try:
            height, width = self._frame().shape[:2]
            max_width, max_height = self.config.max_picture
            scale = min(max_width / width, max_height / height)
            self._picture_size = (int(width * scale), int(height * scale))
            size = (max(640, self._picture_size[0]),
                    self._picture_size[1] + self.STATUS_LINES * self.LINE_HEIGHT + 8)
            screen = pygame.display.set_mode(size)
            pygame.display.set_caption(f"stochact teleop: {self.env.spec.id if self.env.spec else 'task'}")
            font = pygame.font.Font(None, 22)
            clock = pygame.time.Clock()
            while self._tick(screen, font):
                if self.config.realtime:
                    clock.tick(self.fps)
        finally:
            pygame.display.quit()
        return self.recorder.saved

    def _tick(self, screen: pygame.Surface, font: pygame.font.Font) -> bool:
        events = pygame.event.get()
        if any(event.type == pygame.QUIT for event in events):
            return False
        controls = self.source.read(events)
        was_idle = self.recorder.state is not State.RECORDING
        for command in controls.commands:
            if command is Command.QUIT:
                return False
            self.recorder.handle(command)
        recording = self.recorder.state is State.RECORDING
        started = was_idle and recording
        if started or not recording:
            self.mapper.reset(self.recorder.obs)  # a take starts from the task's own gripper state
        if not started:  # the take's first step is the next frame
            self.action = self.mapper(controls)
            self.recorder.step(self.action)
        self._draw(screen, font)
        self.frames += 1
        limit = self.config.max_episodes
        return limit is None or self.recorder.saved < limit

    def _frame(self) -> np.ndarray:
        frame = self.env.render()
        if frame is None:
            raise ValueError("teleop needs the env made with render_mode='rgb_array'")
        return np.asarray(frame, dtype=np.uint8)

    def _draw(self, screen: pygame.Surface, font: pygame.font.Font) -> None:
        frame = self._frame()  # (H, W, 3)
        picture = pygame.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1)))  # wants (W, H, 3)
        screen.fill((20, 20, 20))
        screen.blit(pygame.transform.smoothscale(picture, self._picture_size), (0, 0))
        recording = self.recorder.state is State.RECORDING
        if not recording:
            self._draw_help(screen, font)
        lines = [self.recorder.status()]
        if self.action is not None:
            lines.append(self.mapper.describe(self.action))
        colour = (240, 80, 80) if recording else (220, 220, 220)
        for row, line in enumerate(lines):
            screen.blit(font.render(line, True, colour), (6, self._picture_size[1] + 4 + row * self.LINE_HEIGHT))
        pygame.display.flip()

    def _draw_help(self, screen: pygame.Surface, font: pygame.font.Font) -> None:
        """The input's controls for this task, on a dark panel over the picture's bottom-left corner (free
        in every task's start picture)."""
        keys = self.source.help
        lines = [*keys.get(self.mapper.kind, ()), *keys.get("episode", ())]
        if not lines:
            return
        rendered = [font.render(line, True, (255, 255, 255)) for line in lines]
        panel = pygame.Surface((max(r.get_width() for r in rendered) + 16, len(lines) * self.LINE_HEIGHT + 12),
                               pygame.SRCALPHA)
        panel.fill((0, 0, 0, 170))
        for row, text in enumerate(rendered):
            panel.blit(text, (8, 6 + row * self.LINE_HEIGHT))
        screen.blit(panel, (8, self._picture_size[1] - panel.get_height() - 8))

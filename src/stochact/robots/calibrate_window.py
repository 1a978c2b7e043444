"""The live window of `stochact arm-calibrate`: drag the crop over the picture, record the box's corners from the arm.

The picture is shown at its own resolution (pygame, as the teleop window); a mouse drag marks the crop. With a
Dobot port, keys 1 and 2 take two opposite corners of the workspace box from the arm's current pose, H its home.
"""

from __future__ import annotations

import numpy as np
import pygame

from stochact.robots.camera import Camera, Crop
from stochact.teleop.window import open_display, prepare_display

Corners = list[tuple[float, float, float]]


def _rect(start: tuple[int, int], end: tuple[int, int]) -> Crop | None:
    x0, x1 = sorted((start[0], end[0]))
    y0, y1 = sorted((start[1], end[1]))
    return Crop(x0, y0, x1 - x0, y1 - y0) if min(x1 - x0, y1 - y0) >= 8 else None


def mark(camera: Camera, frame: np.ndarray, port: str | None, crop: Crop | None, corners: Corners,
         home: tuple[float, float, float]) -> tuple[Crop | None, Corners | None, tuple[float, float, float]]:
    """Run the window until Enter (returns the marks) or Esc / close (returns (None, None, home))."""
    arm = None
    if port is not None:
        from stochact.robots.dobot import DobotConfig, DobotMagician

        arm = DobotMagician(DobotConfig(port=port))
    prepare_display()
    open_display()
    pygame.font.init()
    try:
        height, width = frame.shape[:2]
        screen = pygame.display.set_mode((width, height + 48))
        pygame.display.set_caption("stochact arm-calibrate: drag the workspace, Enter to save, Esc to quit")
        font = pygame.font.Font(None, 22)
        start = None
        corners = list(corners)
        while True:
            for event in pygame.event.get():
                if event.type == pygame.QUIT or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
                    return None, None, home
                if event.type == pygame.KEYDOWN and event.key in (pygame.K_RETURN, pygame.K_KP_ENTER):
                    return crop, corners, home
                if event.type == pygame.KEYDOWN and arm is not None and event.key in (pygame.K_1, pygame.K_2, pygame.K_h):
                    pose = tuple(float(v) for v in arm.state().position)
                    if event.key == pygame.K_h:
                        home = pose
                    else:
                        corners[event.key - pygame.K_1] = pose
                if event.type == pygame.MOUSEBUTTONDOWN:
                    start = event.pos
                if event.type == pygame.MOUSEBUTTONUP and start is not None:
                    crop = _rect(start, event.pos) or crop
                    start = None
            frame = camera.read()
            picture = pygame.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1)))
            screen.fill((20, 20, 20))
            screen.blit(picture, (0, 0))
            if crop is not None:
                pygame.draw.rect(screen, (255, 60, 60), (crop.x, crop.y, crop.width, crop.height), 2)
            lines = [f"box {corners[0]} .. {corners[1]} mm, home {home} mm",
                     "drag: crop | 1 / 2 / H: corner / home from the arm | Enter: save | Esc: quit"]
            for row, line in enumerate(lines):
                screen.blit(font.render(line, True, (230, 230, 230)), (6, height + 4 + 22 * row))
            pygame.display.flip()
            pygame.time.wait(50)
    finally:
        pygame.display.quit()
        if arm is not None:
            arm.close()

"""`stochact arm-calibrate`, registered on the main CLI by `register(app)`.

User errors (no such port or camera, permission denied, an arm that stops answering, a bad calibration file) end
in one line on stderr and exit status 1, with the arm stopped.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from stochact.cli_errors import one_line_errors
from stochact.robots import RobotError
from stochact.robots.driver import Workspace

_ERRORS = (RobotError,)
"""This family's own user errors, beside `stochact.cli_errors.USER_ERRORS`."""


def _numbers(text: str, count: int, option: str, kind=float) -> tuple:
    try:
        values = tuple(kind(part) for part in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count:
        raise ValueError(f"{option} must be {count} comma-separated numbers, got {text!r}")
    return values


def arm_calibrate(
    camera: str = typer.Option(..., "--camera", help="Device index (0), video file or stream URL."),
    out: Path = typer.Option(Path("arm-calibration.json"), "--out", help="Calibration file to write."),
    port: Optional[str] = typer.Option(None, "--port", help="The Dobot's port: read workspace corners from the arm."),
    window: bool = typer.Option(True, "--window/--no-window", help="Mark the crop in a live window, or take options."),
    crop: Optional[str] = typer.Option(None, help="X,Y,WIDTH,HEIGHT px of the picture showing the workspace."),
    low: str = typer.Option("180,-100,-20", help="Workspace box's low corner X,Y,Z mm (arm base frame)."),
    high: str = typer.Option("290,100,80", help="Workspace box's high corner X,Y,Z mm."),
    home: str = typer.Option("235,0,40", help="Tool position X,Y,Z mm where every episode starts."),
    right: str = typer.Option("-y", help="Arm axis pointing right in the picture: +x, -x, +y or -y."),
    up: str = typer.Option("+x", help="Arm axis pointing up in the picture."),
) -> None:
    """Mark the workspace in the overhead camera's picture and write the calibration file the real-arm env reads.

    In the window: drag a rectangle over the workspace; with --port, move the arm by hand (unlock button) and press
    1 / 2 at two opposite corners of the box and H at the home position; Enter saves, Esc quits without saving.
    """
    with one_line_errors(also=_ERRORS, interrupted="stopped"):
        from stochact.robots.calibration import Calibration
        from stochact.robots.camera import Crop, OpenCVCamera

        marked = Crop(*_numbers(crop, 4, "--crop", int)) if crop else None
        corners = [_numbers(low, 3, "--low"), _numbers(high, 3, "--high")]
        home_mm = _numbers(home, 3, "--home")
        source = OpenCVCamera(camera)
        try:
            frame = source.read()
            if window:
                from stochact.robots.calibrate_window import mark

                marked, corners, home_mm = mark(source, frame, port, marked, corners, home_mm)
                if marked is None and corners is None:
                    typer.echo("calibration not saved")
                    return
        finally:
            source.close()
        if marked is not None:
            marked.apply(frame)  # refuses a crop that does not fit the picture
        lows = tuple(min(a, b) for a, b in zip(*corners))
        highs = tuple(max(a, b) for a, b in zip(*corners))
        calibration = Calibration(marked, Workspace(lows, highs), home_mm, right, up)
        calibration.save(out)
    view = "centred square" if marked is None else f"{marked.width} x {marked.height} px at ({marked.x}, {marked.y})"
    typer.echo(f"wrote {out}: crop {view}, workspace {lows} .. {highs} mm, home {home_mm} mm")


def register(app: typer.Typer) -> None:
    """Add `arm-calibrate` to the main `stochact` app (`teleop dobot:PORT` and `drive --arm` drive the arm)."""
    app.command("arm-calibrate")(arm_calibrate)

"""Where the workspace is: the camera crop, the box the tool may go in, its home, and the picture's axes.

Written by `stochact arm-calibrate`, read by the real-arm env. The file (JSON)::

    {"format": "stochact-arm-calibration", "version": 1,
     "crop": [x, y, width, height],            px in the camera's picture
     "workspace": {"low": [x, y, z], "high": [x, y, z]},   mm, the arm's base frame
     "home": [x, y, z],                        mm, where every episode starts; inside the workspace
     "picture": {"right": "-y", "up": "+x"}}   the arm axis that points right / up in the cropped picture
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from stochact.outputs import write_text
from stochact.robots.camera import Crop
from stochact.robots.driver import Workspace

FORMAT, VERSION = "stochact-arm-calibration", 1
AXES = ("+x", "-x", "+y", "-y")


def axis_vector(name: str) -> np.ndarray:
    """"+x" -> [1, 0], "-y" -> [0, -1]."""
    if name not in AXES:
        raise ValueError(f"a picture direction must be one of {', '.join(AXES)}, got {name!r}")
    vector = np.zeros(2, dtype=np.int64)
    vector["xy".index(name[1])] = 1 if name[0] == "+" else -1
    return vector


@dataclasses.dataclass(frozen=True)
class Calibration:
    """One arm and camera set up together."""

    crop: Crop | None
    """Part of the camera picture showing the workspace; None: the largest centred square."""
    workspace: Workspace
    home: tuple[float, float, float]
    """Tool position (mm) at the start of every episode; inside `workspace`."""
    right: str = "-y"
    """Arm axis pointing right in the picture (camera above the arm, picture's top away from its base)."""
    up: str = "+x"
    """Arm axis pointing up in the picture."""

    def __post_init__(self) -> None:
        self.workspace.check(self.home, "home")
        right, up = axis_vector(self.right), axis_vector(self.up)
        if abs(int(right @ up)) == 1:
            raise ValueError(f"picture right {self.right!r} and up {self.up!r} must be different arm axes (x and y)")

    @property
    def picture_axes(self) -> np.ndarray:
        """(2, 2) integers whose columns are the arm's (x, y) directions pointing right and up in the picture (what
        `stochact.teleop.inputs.ArmMapper` takes)."""
        return np.stack([axis_vector(self.right), axis_vector(self.up)], axis=1)

    def to_json(self) -> dict[str, Any]:
        crop = None if self.crop is None else [self.crop.x, self.crop.y, self.crop.width, self.crop.height]
        return {"format": FORMAT, "version": VERSION, "crop": crop,
                "workspace": {"low": list(self.workspace.low), "high": list(self.workspace.high)},
                "home": list(self.home), "picture": {"right": self.right, "up": self.up}}

    def save(self, path: str | os.PathLike) -> Path:
        return write_text(path, json.dumps(self.to_json(), indent=2) + "\n")


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read a calibration file; one-line ValueError naming the file and the field that is wrong."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no calibration file {path}; write one with `stochact arm-calibrate --out {path}`")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path} is not a JSON calibration file ({err}); write it again with arm-calibrate") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path} is not a stochact arm calibration (its format field is not {FORMAT!r})")
    if data.get("version") != VERSION:
        raise ValueError(f"{path}: calibration version {data.get('version')!r} is not {VERSION}; calibrate again")
    field = "crop"
    try:
        crop = None if data.get("crop") is None else Crop(*data["crop"])
        field = "workspace"
        workspace = Workspace(tuple(data["workspace"]["low"]), tuple(data["workspace"]["high"]))
        field = "home"
        home = tuple(float(v) for v in data["home"])
        field = "picture"
        picture = data.get("picture", {})
        return Calibration(crop, workspace, home, picture.get("right", "-y"), picture.get("up", "+x"))
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: field {field!r} is wrong ({type(err).__name__}: {err})") from None

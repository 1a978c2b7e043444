"""Shared machinery of the three arm tasks: the MuJoCo scene, the grid-stepped mocap tool, observations.

The paper's arms were jogged with a game controller at 5 Hz: each step moves the end effector by a
fixed increment along x, y and z and opens or closes the gripper. Here the increment is 1 cm on a grid
anchored at the task's home position; the commanded (mocap) position stays on that grid while the tool
itself is dragged there by a weld constraint, so contacts stop it as they would stop a real arm.
"""

from __future__ import annotations

import abc
import os
from pathlib import Path
from typing import Any, Literal

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

ASSETS = Path(__file__).parent / "assets"
STEP = 0.01
"""Tool displacement per unit of a move action (m)."""
CONTROL_DT = 0.2
"""Simulated seconds per env step (5 Hz, as in the paper)."""
FINGER_CLOSED = 0.023
"""Finger actuator target when closed (m of travel from open; fingers meet at the tool axis)."""
FINGER_SPEED = 0.023 / 0.25
"""Rate (m/s) at which the finger set-point follows an open/close command: a full stroke takes 0.25 s,
as small grippers do, so a grip or a release takes effect about half way through a step."""

ObsMode = Literal["image", "state"]


class ArmEnv(gymnasium.Env, abc.ABC):
    """Base of the arm tasks; subclasses set the scene, the reset layout and the success test.

    Subclasses define `SCENE` (MJCF file in assets/), `HOME` (tool home, m), `GRID_LOW`/`GRID_HIGH`
    (workspace bounds in grid steps from home), `MODES`, and implement `_reset_task`,
    `_object_state`, `_object_state_size` and `_evaluate`.

    Arguments shared by every task: `obs_mode` ("image": the top camera; "state": object poses), `image_size` (the
    camera image's side, px), `render_mode` (None or "rgb_array") and `first_frame` (with "image": also
    `first_image`, the camera image taken at reset, before the tool moves, in every observation of the episode).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}
    SCENE: str
    HOME: tuple[float, float, float]
    GRID_LOW: tuple[int, int, int]
    GRID_HIGH: tuple[int, int, int]
    MODES: tuple[str, ...] = ()
    SUBSTEP_CHUNK = 5
    """Physics substeps between contact checks (`_after_substeps`), so brief touches are not missed."""
    RESET_OPTIONS: frozenset[str] = frozenset()
    """Keys a task accepts in `reset(options=...)`."""

    def __init__(
        self,
        obs_mode: ObsMode = "image",
        image_size: int = 150,
        render_mode: str | None = None,
        first_frame: bool = False,
    ):
        if obs_mode not in ("image", "state"):
            raise ValueError(f"obs_mode must be 'image' or 'state', got {obs_mode!r}")
        if not isinstance(image_size, (int, np.integer)) or not 16 <= image_size <= 640:
            raise ValueError(f"image_size must be an int in [16, 640], got {image_size!r}")
        if first_frame and obs_mode != "image":
            raise ValueError("first_frame=True needs obs_mode='image': it adds the episode's first camera image")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.obs_mode = obs_mode
        self.image_size = int(image_size)
        self.render_mode = render_mode
        self.first_frame = bool(first_frame)

        self.model = self._scene().compile()
        self.data = mujoco.MjData(self.model)
        self.n_substeps = round(CONTROL_DT / self.model.opt.timestep)
        if self.n_substeps % self.SUBSTEP_CHUNK:
            raise ValueError(f"{CONTROL_DT} s is not a whole number of {self.SUBSTEP_CHUNK}-substep chunks")
        self.dt = self.n_substeps * self.model.opt.timestep

        m = self.model
        self._ee_site = m.site("ee").id
        self._tool_qpos = np.array([m.joint(f"tool_{a}").qposadr[0] for a in "xyz"])
        self._finger_act = np.array([m.actuator("finger_l").id, m.actuator("finger_r").id])
        self._finger_qpos = np.array([m.joint(j).qposadr[0] for j in ("finger_l", "finger_r")])
        self.tool_geoms = np.array([m.geom(n).id for n in ("palm", "finger_l", "finger_r")])
        self.finger_geoms = self.tool_geoms[1:]
        self.home = np.asarray(self.HOME, dtype=np.float64)
        self.grid_low = np.asarray(self.GRID_LOW, dtype=np.int64)
        self.grid_high = np.asarray(self.GRID_HIGH, dtype=np.int64)

        self.action_space = spaces.MultiDiscrete([3, 3, 3, 2])
        frame = spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8)
        view = (
            {"image": frame, **({"first_image": frame} if self.first_frame else {})}
            if obs_mode == "image"
            else {"object_state": spaces.Box(-1.0, 1.0, (self._object_state_size(),), np.float32)}
        )
        self.observation_space = spaces.Dict(
            {
                **view,
                "ee_pos": spaces.Box(-1.0, 1.0, (3,), np.float32),
                "gripper": spaces.Box(0.0, 1.0, (1,), np.float32),
            }
        )
        self._renderer: mujoco.Renderer | None = None
        self.grid = np.zeros(3, dtype=np.int64)  # commanded tool position, grid steps from home
        self.gripper_closed = False
        self.mode: str | None = None
        self._failure: str | None = None
        self._first_image: np.ndarray | None = None

    # -- task hooks -------------------------------------------------------------------------------
    def _scene(self) -> mujoco.MjSpec:
        """The task's scene before it is compiled; a task whose robot differs edits it here."""
        return mujoco.MjSpec.from_file(str(ASSETS / self.SCENE))

    @abc.abstractmethod
    def _object_state_size(self) -> int:
        """Length of the `object_state` observation."""

    @abc.abstractmethod
    def _reset_task(self, options: dict[str, Any]) -> None:
        """Place objects and targets (from `self.np_random`) and set the initial gripper state."""

    @abc.abstractmethod
    def _object_state(self) -> np.ndarray:
        """The objects' poses / targets a state-based policy needs."""

    @abc.abstractmethod
    def _evaluate(self) -> tuple[bool, str | None]:
        """(is_success, failure reason or None) after a step; may also update `self.mode`."""

    def _after_substeps(self) -> None:
        """Called every `SUBSTEP_CHUNK` physics substeps; tasks record transient events here."""

    # -- gymnasium API ----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - self.RESET_OPTIONS
        if unknown:
            known = ", ".join(sorted(self.RESET_OPTIONS)) or "none"
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; {type(self).__name__} accepts: {known}")
        mujoco.mj_resetData(self.model, self.data)
        self.grid[:] = 0
        self.mode = None
        self._failure = None
        self.gripper_closed = False
        self._reset_task(options)
        self.data.qpos[self._tool_qpos] = self.home
        self.data.mocap_pos[0] = self.home
        ctrl = FINGER_CLOSED if self.gripper_closed else 0.0
        self.data.ctrl[self._finger_act] = ctrl
        self.data.qpos[self._finger_qpos] = ctrl
        mujoco.mj_forward(self.model, self.data)
        mujoco.mj_step(self.model, self.data, nstep=25)  # let objects settle on the table (0.1 s)
        self._first_image = self._render_image() if self.first_frame else None
        return self._observation(), self._info(False)

    def step(self, action):
        move, close = self._validate_action(action)
        self.grid = np.clip(self.grid + move, self.grid_low, self.grid_high)
        self.gripper_closed = close
        self.data.mocap_pos[0] = self.commanded_pos
        goal = FINGER_CLOSED if close else 0.0
        max_change = FINGER_SPEED * self.SUBSTEP_CHUNK * self.model.opt.timestep
        for _ in range(self.n_substeps // self.SUBSTEP_CHUNK):
            ctrl = self.data.ctrl[self._finger_act[0]]
            self.data.ctrl[self._finger_act] = ctrl + np.clip(goal - ctrl, -max_change, max_change)
            mujoco.mj_step(self.model, self.data, nstep=self.SUBSTEP_CHUNK)
            self._after_substeps()
        success, failure = self._evaluate()
        self._failure = failure
        terminated = success or failure is not None
        return self._observation(), float(success), terminated, False, self._info(success)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return self._render_image()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- helpers ----------------------------------------------------------------------------------
    @property
    def commanded_pos(self) -> np.ndarray:
        """Where the tool is being driven (mocap target), m."""
        return self.home + STEP * self.grid

    @property
    def ee_pos(self) -> np.ndarray:
        """Actual fingertip-level position of the tool, m."""
        return self.data.site_xpos[self._ee_site].copy()

    @property
    def finger_travel(self) -> float:
        """How far the fingers have closed, m (0 open, FINGER_CLOSED when they meet)."""
        return float(self.data.qpos[self._finger_qpos].mean())

    def geom_contact(self, geoms_a: np.ndarray, geoms_b: np.ndarray) -> bool:
        """Whether any active contact pairs a geom of `geoms_a` with one of `geoms_b`."""
        n = self.data.ncon
        if n == 0:
            return False
        pairs = self.data.contact.geom[:n]
        a0, a1 = np.isin(pairs[:, 0], geoms_a), np.isin(pairs[:, 1], geoms_a)
        b0, b1 = np.isin(pairs[:, 0], geoms_b), np.isin(pairs[:, 1], geoms_b)
        return bool(np.any((a0 & b1) | (a1 & b0)))

    def _validate_action(self, action) -> tuple[np.ndarray, bool]:
        arr = np.asarray(action)
        if arr.shape != (4,):
            raise ValueError(f"action must have shape (4,) [x, y, z, gripper], got shape {arr.shape}")
        if not np.issubdtype(arr.dtype, np.number) or not np.all(np.isfinite(arr)):
            raise ValueError(f"action must be 4 finite integers, got {arr!r}")
        if not np.all(arr == np.round(arr)):
            raise ValueError(f"action entries must be whole numbers, got {arr!r}")
        arr = arr.astype(np.int64)
        if np.any(arr < 0) or np.any(arr >= self.action_space.nvec):
            raise ValueError(f"action {arr.tolist()} outside MultiDiscrete([3, 3, 3, 2])")
        return arr[:3] - 1, bool(arr[3])

    def _render_image(self) -> np.ndarray:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.image_size, self.image_size)
        self._renderer.update_scene(self.data, camera="top")
        return self._renderer.render()

    def _observation(self) -> dict[str, np.ndarray]:
        if self.obs_mode == "image":
            view = {"image": self._render_image()}
            if self.first_frame:
                view["first_image"] = self._first_image.copy()
        else:
            view = {"object_state": self._object_state().astype(np.float32)}
        return {
            **view,
            "ee_pos": self.ee_pos.astype(np.float32),
            "gripper": np.array([float(self.gripper_closed)], dtype=np.float32),
        }

    def _info(self, success: bool) -> dict[str, Any]:
        return {"is_success": bool(success), "failure": self._failure, "mode": self.mode}

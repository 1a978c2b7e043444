"""What a policy reads and emits, derived from Gymnasium spaces.

An action is one vector of dimensions, each categorical (from `Discrete`, `MultiDiscrete`, `MultiBinary`) or
continuous (from `Box`); a `Tuple` of those is a mixed action, flattened in order. Inside the model every action is a
float tensor (B, D) whose categorical entries hold the category index (0..size-1) and whose continuous entries hold the
value. Observations are `Box` vectors, `Box` uint8 images (H, W, C), or a `Dict` of those.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from gymnasium import spaces

DimKind = Literal["categorical", "continuous"]
FieldKind = Literal["vector", "image"]

Observation = np.ndarray | dict[str, np.ndarray]


@dataclass(frozen=True)
class ActionDim:
    """One action dimension. `offset` is the env value of category 0 (`Discrete(start=...)`)."""

    kind: DimKind
    size: int = 0
    offset: int = 0
    low: float = -math.inf
    high: float = math.inf
    binned: bool = False
    """A categorical dimension whose categories are bins of a continuous one (`stochact.model.action_bins`)."""

    def space(self) -> spaces.Space:
        """This dimension alone as a Gymnasium space: `Discrete` for a categorical one, a 1-D `Box` otherwise."""
        if self.kind == "categorical":
            return spaces.Discrete(self.size, start=self.offset)
        return spaces.Box(self.low, self.high, (1,), np.float32)


def _action_dims(space: spaces.Space) -> list[ActionDim]:
    if isinstance(space, spaces.Discrete):
        return [ActionDim("categorical", int(space.n), int(space.start))]
    if isinstance(space, spaces.MultiDiscrete):
        if space.nvec.ndim != 1:
            raise ValueError(f"MultiDiscrete actions must be 1-D, got nvec of shape {space.nvec.shape}")
        return [ActionDim("categorical", int(n), int(s)) for n, s in zip(space.nvec, space.start)]
    if isinstance(space, spaces.MultiBinary):
        if np.ndim(space.n) != 0:
            raise ValueError(f"MultiBinary actions must be 1-D, got n={space.n}")
        return [ActionDim("categorical", 2) for _ in range(int(space.n))]
    if isinstance(space, spaces.Box):
        if len(space.shape) != 1 or not np.issubdtype(space.dtype, np.floating):
            raise ValueError(f"Box actions must be 1-D floating point, got shape {space.shape} dtype {space.dtype}")
        return [ActionDim("continuous", low=float(lo), high=float(hi)) for lo, hi in zip(space.low, space.high)]
    if isinstance(space, spaces.Tuple):
        if any(isinstance(s, spaces.Tuple) for s in space.spaces):
            raise ValueError("nested Tuple action spaces are not supported; flatten them into one Tuple")
        return [dim for sub in space.spaces for dim in _action_dims(sub)]
    raise ValueError(
        f"unsupported action space {space!r}; use Discrete, MultiDiscrete, MultiBinary, Box or a Tuple of those"
    )


class ActionSpec:
    """The action space as a flat list of typed dimensions, with conversion to and from the env's layout."""

    def __init__(self, space: spaces.Space, binned: Sequence[int] = ()):
        """`binned`: the dimensions (categorical in `space`) that stand for bins of continuous ones."""
        self.space = space
        dims = _action_dims(space)
        self.dims: tuple[ActionDim, ...] = tuple(replace(d, binned=True) if i in binned else d for i, d in enumerate(dims))
        self._offsets = np.array([d.offset for d in self.dims], dtype=np.float64)
        self._categorical = np.array([d.kind == "categorical" for d in self.dims])

    def __len__(self) -> int:
        return len(self.dims)

    @property
    def all_categorical(self) -> bool:
        return bool(self._categorical.all())

    @property
    def from_continuous(self) -> bool:
        """Whether any dimension is continuous in the environment, kept continuous or binned."""
        return any(d.kind == "continuous" or d.binned for d in self.dims)

    @property
    def categorical_mask(self) -> np.ndarray:
        return self._categorical.copy()

    @property
    def num_joint_values(self) -> int:
        """Size of the joint space of an all-categorical action."""
        return math.prod(d.size for d in self.dims) if self.all_categorical else 0

    def repeated(self, times: int) -> ActionSpec:
        """`times` consecutive actions as one action (an action chunk): these dimensions, repeated in order, so
        dimension `t * len(self) + d` is dimension d of step t. The spec itself for `times` 1."""
        if times == 1:
            return self
        binned = [t * len(self) + i for t in range(times) for i, d in enumerate(self.dims) if d.binned]
        return ActionSpec(spaces.Tuple([dim.space() for dim in self.dims] * times), binned)

    def to_model(self, actions: Any) -> np.ndarray:
        """Env-layout actions (batched) -> float32 (B, D) of category indices / values, validated."""
        if isinstance(self.space, spaces.Tuple):
            if isinstance(actions, np.ndarray):  # already flat (B, D), e.g. from a dataset
                flat = actions
            else:
                flat = np.concatenate([np.asarray(a).reshape(len(a), -1) for a in actions], axis=1)
        elif isinstance(self.space, spaces.Discrete):
            flat = np.asarray(actions).reshape(-1, 1)
        else:
            flat = np.asarray(actions)
        if flat.ndim != 2 or flat.shape[1] != len(self.dims):
            raise ValueError(
                f"actions must have shape (batch, {len(self.dims)}) for {self.space}, got {np.shape(flat)}"
            )
        flat = flat.astype(np.float64)
        if not np.isfinite(flat).all():
            raise ValueError("actions contain NaN or infinite values")
        indices = flat - self._offsets
        cat = self._categorical
        sizes = np.array([d.size for d in self.dims])
        if cat.any():
            values = indices[:, cat]
            bad = (values != np.round(values)) | (values < 0) | (values >= sizes[cat])
            if bad.any():
                row, col = np.argwhere(bad)[0]
                dim = np.flatnonzero(cat)[col]
                raise ValueError(
                    f"action dimension {dim} has value {flat[row, dim]:g}, outside its categories "
                    f"{self.dims[dim].offset}..{self.dims[dim].offset + self.dims[dim].size - 1}"
                )
        for i, dim in enumerate(self.dims):
            if dim.kind == "continuous":
                column = flat[:, i]
                if (column < dim.low - 1e-6).any() or (column > dim.high + 1e-6).any():
                    raise ValueError(
                        f"action dimension {i} has values in [{column.min():.4g}, {column.max():.4g}], "
                        f"outside its bounds [{dim.low:.4g}, {dim.high:.4g}]"
                    )
        return indices.astype(np.float32)

    def from_model(self, values: np.ndarray) -> Any:
        """Float (B, D) model output -> actions in the env's dtype and shape (flat (B, D) for Tuple spaces)."""
        flat = values.astype(np.float64) + self._offsets
        if isinstance(self.space, spaces.Discrete):
            return np.rint(flat[:, 0]).astype(self.space.dtype)
        if isinstance(self.space, spaces.Box):
            return np.clip(flat, self.space.low, self.space.high).astype(self.space.dtype)
        if isinstance(self.space, (spaces.MultiDiscrete, spaces.MultiBinary)):
            return np.rint(flat).astype(self.space.dtype)
        return flat.astype(np.float32)  # mixed: one float vector, categorical entries integral

    def unflatten(self, action: np.ndarray) -> Any:
        """One flat mixed action (D,) -> the Tuple the env's `step` expects; identity for other spaces."""
        if not isinstance(self.space, spaces.Tuple):
            return action
        parts, start = [], 0
        for sub in self.space.spaces:
            width = len(_action_dims(sub))
            chunk = np.asarray(action[start : start + width])
            start += width
            parts.append(int(chunk[0]) if isinstance(sub, spaces.Discrete) else chunk.astype(sub.dtype))
        return tuple(parts)


@dataclass(frozen=True)
class ObservationField:
    """One observation entry: `key` is None for a non-Dict space."""

    key: str | None
    kind: FieldKind
    shape: tuple[int, ...]


def _is_image(space: spaces.Box) -> bool:
    return space.dtype == np.uint8 and len(space.shape) == 3 and space.shape[-1] in (1, 3, 4)


def _field(key: str | None, space: spaces.Space) -> ObservationField:
    if isinstance(space, spaces.MultiBinary):
        return ObservationField(key, "vector", (int(np.prod(space.shape)),))
    if not isinstance(space, spaces.Box):
        raise ValueError(
            f"unsupported observation space {space!r} at key {key!r}; use Box vectors, uint8 Box images or a Dict"
        )
    if _is_image(space):
        return ObservationField(key, "image", tuple(int(s) for s in space.shape))
    return ObservationField(key, "vector", (int(np.prod(space.shape)),))


class ObservationSpec:
    """The observation space as named fields; validates batches and turns them into float/uint8 arrays."""

    def __init__(self, space: spaces.Space):
        self.space = space
        if isinstance(space, spaces.Dict):
            self.fields = tuple(_field(key, sub) for key, sub in space.spaces.items())
        else:
            self.fields = (_field(None, space),)
        self._raw_shapes = (
            {key: sub.shape for key, sub in space.spaces.items()} if isinstance(space, spaces.Dict) else {None: space.shape}
        )

    @property
    def is_dict(self) -> bool:
        return isinstance(self.space, spaces.Dict)

    def batch(self, observations: Observation) -> dict[str | None, np.ndarray]:
        """Validate a batch (leading batch dimension) and return {key: array}, vectors flattened to (B, n)."""
        if self.is_dict:
            if not isinstance(observations, dict):
                raise ValueError(f"observations must be a dict with keys {list(self._raw_shapes)}, got {type(observations).__name__}")
            missing = set(self._raw_shapes) - set(observations)
            if missing:
                raise ValueError(f"observation batch is missing keys {sorted(missing)}")
            items = {key: np.asarray(observations[key]) for key in self._raw_shapes}
        else:
            if isinstance(observations, dict):
                raise ValueError("observations must be an array for a non-Dict observation space, got a dict")
            items = {None: np.asarray(observations)}
        out: dict[str | None, np.ndarray] = {}
        sizes = set()
        for field in self.fields:
            array = items[field.key]
            raw = self._raw_shapes[field.key]
            where = f" at key {field.key!r}" if field.key is not None else ""
            if array.shape[1:] != tuple(raw):
                raise ValueError(f"observation{where} must have shape (batch, {', '.join(map(str, raw))}), got {array.shape}")
            if field.kind == "image":
                if array.dtype != np.uint8:
                    raise ValueError(f"image observation{where} must be uint8, got {array.dtype}")
            else:
                if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
                    raise ValueError(f"observation{where} must be numeric, got {array.dtype}")
                array = array.reshape(len(array), -1).astype(np.float32)
                if not np.isfinite(array).all():
                    raise ValueError(f"observation{where} contains NaN or infinite values")
            sizes.add(len(array))
            out[field.key] = array
        if len(sizes) != 1:
            raise ValueError(f"observation entries disagree on the batch size: {sorted(sizes)}")
        return out


def space_to_json(space: spaces.Space) -> dict[str, Any]:
    """A JSON-able description that `space_from_json` rebuilds exactly (for checkpoints and datasets)."""
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "low": space.low.tolist(),
            "high": space.high.tolist(),
            "shape": list(space.shape),
            "dtype": str(space.dtype),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.MultiDiscrete):
        return {"type": "MultiDiscrete", "nvec": space.nvec.tolist(), "start": space.start.tolist()}
    if isinstance(space, spaces.MultiBinary):
        return {"type": "MultiBinary", "n": np.asarray(space.n).tolist()}
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": {key: space_to_json(sub) for key, sub in space.spaces.items()}}
    if isinstance(space, spaces.Tuple):
        return {"type": "Tuple", "spaces": [space_to_json(sub) for sub in space.spaces]}
    raise ValueError(f"cannot serialise space {space!r}")


MAX_SPACE_SIZE = 2**24
"""Most categories one dimension of a stored space may have, and most elements one stored Box may have (a
1080p RGB frame is 6.2M): a description asking for more is damaged, and is refused before anything is allocated."""


def space_from_json(data: Any) -> spaces.Space:
    """Rebuild a space from `space_to_json`'s description; a Box's bounds may be scalars given its `shape`.

    The description comes from a file, so anything malformed, of the wrong type or absurdly large is a ValueError
    naming it, raised before the space is built.
    """
    if not isinstance(data, dict):
        raise ValueError(f"a space description must be a JSON object, got {preview(data)}")
    kind = data.get("type")
    if kind == "Box":
        return _box_from_json(data)
    if kind == "Discrete":
        return spaces.Discrete(_size(data.get("n"), "Discrete n"), start=_integer(data.get("start", 0), "Discrete start"))
    if kind == "MultiDiscrete":
        nvec = _sizes(data.get("nvec"), "MultiDiscrete nvec")
        start = _integers(data.get("start", [0] * len(nvec)), "MultiDiscrete start")
        if len(start) != len(nvec):
            raise ValueError(f"MultiDiscrete start has {len(start)} entries but nvec has {len(nvec)}")
        return spaces.MultiDiscrete(np.array(nvec), start=np.array(start))
    if kind == "MultiBinary":
        n = data.get("n")
        return spaces.MultiBinary(_sizes(n, "MultiBinary n") if isinstance(n, list) else _size(n, "MultiBinary n"))
    if kind == "Dict":
        if not isinstance(data.get("spaces"), dict):
            raise ValueError(f"Dict space needs an object of spaces, got {preview(data.get('spaces'))}")
        return spaces.Dict({key: space_from_json(sub) for key, sub in data["spaces"].items()})
    if kind == "Tuple":
        if not isinstance(data.get("spaces"), list):
            raise ValueError(f"Tuple space needs a list of spaces, got {preview(data.get('spaces'))}")
        return spaces.Tuple([space_from_json(sub) for sub in data["spaces"]])
    raise ValueError(f"unknown space type {kind!r} in {preview(data)}")


def _box_from_json(data: dict[str, Any]) -> spaces.Box:
    name = data.get("dtype")
    try:
        dtype = np.dtype(name) if isinstance(name, str) else None
    except TypeError:
        dtype = None
    if dtype is None or not (np.issubdtype(dtype, np.number) or dtype == np.bool_):
        raise ValueError(f"Box dtype must name a numeric dtype, got {preview(name)}")
    try:
        low, high = np.asarray(data.get("low"), dtype=dtype), np.asarray(data.get("high"), dtype=dtype)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"Box bounds must be numbers or nested lists of {dtype}, got {preview(data)}") from None
    shape = tuple(_integers(data["shape"], "Box shape")) if "shape" in data else low.shape
    if any(n < 0 for n in shape) or math.prod(shape) > MAX_SPACE_SIZE:
        raise ValueError(f"Box shape {shape} is negative or larger than {MAX_SPACE_SIZE} elements")
    for bound_name, bound in (("low", low), ("high", high)):
        if bound.shape not in ((), shape):
            raise ValueError(f"Box {bound_name} has shape {bound.shape}, not the Box's {shape}")
    low, high = np.broadcast_to(low, shape), np.broadcast_to(high, shape)
    if np.issubdtype(dtype, np.floating) and (np.isnan(low).any() or np.isnan(high).any()):
        raise ValueError(f"Box bounds hold NaN in {preview(data)}")
    if (low > high).any():
        raise ValueError(f"Box low exceeds high in {preview(data)}")
    return spaces.Box(low.copy(), high.copy(), dtype=dtype)


def _integer(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or abs(value) > 2**62:
        raise ValueError(f"{what} must be an integer, got {preview(value)}")
    return value


def _integers(values: Any, what: str) -> list[int]:
    if not isinstance(values, list) or len(values) > MAX_SPACE_SIZE:
        raise ValueError(f"{what} must be a list of integers, got {preview(values)}")
    return [_integer(value, what) for value in values]


def _size(value: Any, what: str) -> int:
    if not 1 <= _integer(value, what) <= MAX_SPACE_SIZE:
        raise ValueError(f"{what} must be in [1, {MAX_SPACE_SIZE}], got {value}")
    return value


def _sizes(values: Any, what: str) -> list[int]:
    sizes = _integers(values, what)
    if not sizes:
        raise ValueError(f"{what} must not be empty")
    return [_size(value, what) for value in sizes]


def preview(value: Any) -> str:
    """A value read from a file, cut to a readable length for an error message."""
    text = repr(value)
    return text if len(text) <= 120 else text[:117] + "..."

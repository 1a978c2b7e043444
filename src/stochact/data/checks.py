"""The checks every dataset reader (HDF5, LeRobot, Minari, streamed HDF5) applies to what a file declares.

A dataset is data from anywhere: its sizes, types and paths are checked before anything is built from them,
and each refusal is one ValueError naming the file and the field. Sizes are checked before allocation: what a
file declares (shape × dtype) is charged to a `Budget` of bytes and compared with the bytes the file stores;
image sides, vector sizes and category counts are bounded. Values are checked once read: finite floats,
lengths that agree, a positive finite frame rate. Nothing is coerced: a value of the wrong type is refused.
"""

from __future__ import annotations

import json
import math
import os
import re
import resource
import string
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Collection, Mapping

import h5py
import numpy as np
from gymnasium import spaces

from stochact.model.spaces import preview

MEMORY_FRACTION = 0.5
"""Default memory budget as a fraction of the memory free when reading starts: loading reads every episode and
then concatenates them, so it peaks at about twice what the arrays declare."""
MAX_COMPRESSION_RATIO = 4096
"""Most a compressed dataset may expand on reading (deflate cannot pass 1032:1); a dataset that declares more
elements than its stored bytes can hold is damaged, and is refused before memory is allocated for it."""
MAX_IMAGE_SIDE = 4096
"""Longest image side read (a 4K frame is 3840 wide)."""
MAX_VECTOR_SIZE = 2**16
"""Most elements of one non-image observation or of the flat action: the encoder's first layer grows with it."""
MAX_CATEGORIES = 2**16
"""Most categories of one discrete action or observation dimension: a categorical head grows with it."""
MAX_JSON_BYTES = 64 * 2**20
"""Largest metadata JSON file read (a LeRobot info.json or a Minari metadata.json is a few kilobytes)."""
MAX_TEMPLATE_WIDTH = 32
"""Widest field in a path template such as LeRobot's `{chunk_index:03d}`."""

_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([kmgt]?)i?b?\s*$", re.IGNORECASE)


# ----------------------------------------------------------------------------------------------- memory
def default_memory_budget() -> int:
    """`MEMORY_FRACTION` of the memory free now, in bytes: free RAM, or the room left under an address-space
    limit (`ulimit -v`) where that is smaller."""
    free = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    limit = resource.getrlimit(resource.RLIMIT_AS)[0]
    if limit != resource.RLIM_INFINITY:
        with open("/proc/self/statm") as statm:
            mapped = int(statm.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        free = min(free, max(0, limit - mapped))
    return int(free * MEMORY_FRACTION)


def parse_size(text: str) -> int:
    """'8G', '512MiB', '1.5GB' or a plain number of bytes -> bytes (K/M/G/T are powers of 1024)."""
    match = _SIZE.match(text)
    if match is None:
        raise ValueError(f"memory budget must be a size like 8G, 512M or a number of bytes, got {text!r}")
    number, unit = match.groups()
    return int(float(number) * 1024 ** " kmgt".index(unit.lower() or " "))


@dataclass
class Budget:
    """Bytes of arrays a reader may still build from one dataset; each declared array is charged before it is read."""

    limit: int
    """Bytes in all; `--memory-budget` sets it, else `default_memory_budget()`."""
    used: int = 0

    def __post_init__(self) -> None:
        if self.limit < 0:
            raise ValueError(f"memory budget must be >= 0 bytes, got {self.limit}")

    @classmethod
    def of(cls, memory_budget: int | Budget | None) -> Budget:
        """A budget of `memory_budget` bytes (`default_memory_budget()` when None); a Budget is shared as it is."""
        if isinstance(memory_budget, Budget):
            return memory_budget
        return cls(default_memory_budget() if memory_budget is None else int(memory_budget))

    def take(self, file: Path | str, field: str, nbytes: int) -> None:
        if self.used + nbytes > self.limit:
            raise ValueError(
                f"{file}: {field} needs {nbytes:,} bytes, which takes the dataset's arrays past the memory budget of "
                f"{self.limit:,} bytes ({self.used:,} used); raise it with --memory-budget if the file is genuine"
            )
        self.used += nbytes


def check_array_decl(
    file: Path | str,
    field: str,
    shape: tuple[int, ...],
    dtype: np.dtype,
    budget: Budget,
    *,
    stored_bytes: int | None = None,
    compressed: bool = False,
) -> None:
    """Check an array a file declares, before it is built: image sides, the bytes stored for it (at most
    `MAX_COMPRESSION_RATIO` times less when `compressed`), then charge its bytes to `budget`."""
    dtype = np.dtype(dtype)
    if any(not isinstance(n, (int, np.integer)) or n < 0 for n in shape):
        raise ValueError(f"{file}: {field} declares shape {preview(shape)}; expected non-negative integers")
    if dtype == np.uint8 and len(shape) == 4 and max(shape[1:3]) > MAX_IMAGE_SIDE:
        raise ValueError(f"{file}: {field} declares images of {shape[1]}x{shape[2]}; sides are limited to {MAX_IMAGE_SIDE}")
    nbytes = math.prod(int(n) for n in shape) * dtype.itemsize
    if stored_bytes is not None and nbytes > 0:
        room = stored_bytes * MAX_COMPRESSION_RATIO if compressed else stored_bytes
        if nbytes > room:
            raise ValueError(f"{file}: {field} declares shape {tuple(shape)} ({nbytes:,} bytes) but stores only {stored_bytes:,} bytes")
    budget.take(file, field, nbytes)


def check_image_size(file: Path | str, field: str, height: int, width: int) -> None:
    if not (0 < height <= MAX_IMAGE_SIDE and 0 < width <= MAX_IMAGE_SIDE):
        raise ValueError(f"{file}: {field} has {height}x{width} images; sides must be 1 to {MAX_IMAGE_SIDE}")


# ----------------------------------------------------------------------------------------------- values
def check_finite(file: Path | str, field: str, values: np.ndarray) -> None:
    """Refuse NaN or infinite floats, naming the first one's step (and dimension)."""
    if np.issubdtype(values.dtype, np.floating) and not np.isfinite(values).all():
        index = np.argwhere(~np.isfinite(values))[0]
        where = f"step {index[0]}" + (f", dimension {index[1]}" if values.ndim == 2 else "")
        raise ValueError(f"{file}: {field} has a non-finite value ({values[tuple(index)]}) at {where}")


def check_lengths(file: Path | str, lengths: Mapping[str, int]) -> int:
    """The one length all `lengths` share; ValueError listing them when they disagree."""
    if len(set(lengths.values())) > 1:
        listed = ", ".join(f"{name} {length}" for name, length in lengths.items())
        raise ValueError(f"{file}: lengths disagree: {listed}")
    return next(iter(lengths.values()))


def check_fps(file: Path | str, value: Any) -> float:
    """A frame rate: a positive finite number (not a bool, a string or a list)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{file}: fps must be a positive finite number, got {preview(value)}")
    return float(value)


def check_type(file: Path | str, field: str, value: Any, kind: type | tuple[type, ...]) -> Any:
    """`value` if it has JSON type `kind` (a bool is no int here); else ValueError naming the field."""
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if (isinstance(value, bool) and bool not in kinds) or not isinstance(value, kinds):
        names = " or ".join(k.__name__ for k in kinds)
        raise ValueError(f"{file}: {field} must be a {names}, got {preview(value)}")
    return value


def check_env_args(file: Path | str, env_args: Any) -> dict[str, Any]:
    """robomimic-style env_args: an object whose env_name, env_kwargs, type and expert_options have their types."""
    check_type(file, "env_args", env_args, dict)
    for key, kind in (("env_name", str), ("env_kwargs", dict), ("type", int), ("expert_options", dict)):
        if env_args.get(key) is not None:
            check_type(file, f"env_args {key}", env_args[key], kind)
    return env_args


def check_space(file: Path | str, field: str, space: spaces.Space) -> None:
    """Bound a space's size: image sides, vector elements and categories per dimension (see the MAX_* limits)."""
    if isinstance(space, spaces.Dict):
        for key, sub in space.spaces.items():
            check_space(file, f"{field} {key!r}", sub)
    elif isinstance(space, spaces.Tuple):
        for index, sub in enumerate(space.spaces):
            check_space(file, f"{field} [{index}]", sub)
    elif isinstance(space, spaces.Box) and space.dtype == np.uint8 and len(space.shape) == 3:
        check_image_size(file, field, *space.shape[:2])
    elif isinstance(space, (spaces.Box, spaces.MultiBinary)):
        if math.prod(space.shape) > MAX_VECTOR_SIZE:
            raise ValueError(f"{file}: {field} has shape {space.shape}; a non-image space may hold {MAX_VECTOR_SIZE} elements")
    elif isinstance(space, (spaces.Discrete, spaces.MultiDiscrete)):
        counts = np.atleast_1d(space.n if isinstance(space, spaces.Discrete) else space.nvec)
        if counts.size > MAX_VECTOR_SIZE or counts.max(initial=0) > MAX_CATEGORIES:
            raise ValueError(
                f"{file}: {field} {space} has more than {MAX_CATEGORIES} categories in a dimension (or more than "
                f"{MAX_VECTOR_SIZE} dimensions); store the real action_space with the data"
            )


# ----------------------------------------------------------------------------------------------- files
def load_json(path: Path, max_bytes: int = MAX_JSON_BYTES) -> Any:
    """A metadata JSON file, parsed; ValueError naming it when larger than `max_bytes`, not UTF-8, malformed or
    nested too deep."""
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    size = path.stat().st_size
    if size > max_bytes:
        raise ValueError(f"{path} is {size:,} bytes; a file of its kind may have {max_bytes:,}")
    return parse_json(path.read_bytes(), str(path))


def parse_json(raw: str | bytes, where: str) -> Any:
    try:
        return json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError, TypeError) as err:
        raise ValueError(f"{where} is not valid JSON: {str(err).splitlines()[0]}") from None
    except RecursionError:
        raise ValueError(f"{where} is JSON nested too deeply to read") from None


def inside(root: Path, relative: str, field: str) -> Path:
    """`root / relative`, refused when `relative` is absolute or the path resolves (through `..` or a symbolic
    link) outside `root`: a dataset reads only its own files."""
    path = root / relative
    if Path(relative).is_absolute() or not path.resolve().is_relative_to(root.resolve()):
        raise ValueError(f"{root}: {field} {preview(relative)} points outside the dataset folder")
    return path


def check_path_template(file: Path | str, field: str, template: Any, names: Collection[str]) -> str:
    """A `str.format` path template whose fields are among `names`, with widths of at most MAX_TEMPLATE_WIDTH."""
    check_type(file, field, template, str)
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as err:
        raise ValueError(f"{file}: {field} {preview(template)} is not a format string: {err}") from None
    for _, name, spec, conversion in parts:
        if name is None:
            continue
        widths = [int(number) for number in re.findall(r"\d+", spec or "")]
        if name not in names or conversion or "{" in (spec or "") or any(w > MAX_TEMPLATE_WIDTH for w in widths):
            raise ValueError(
                f"{file}: {field} {preview(template)} has field {{{name}:{spec}}}; allowed are {sorted(names)} "
                f"with widths up to {MAX_TEMPLATE_WIDTH}"
            )
    return template


def check_hdf5_links(file: h5py.File, path: Path, allow_external: bool = False) -> None:
    """Refuse external links, datasets stored in external raw files and virtual datasets: each reads bytes from
    outside `path`. Links are walked without following them (libhdf5 visits each object once)."""
    if allow_external:
        return

    def refusal(name: str, link: h5py.HardLink | h5py.SoftLink | h5py.ExternalLink) -> str | None:
        # Returned, not raised: an exception inside libhdf5's visit breaks h5py's lock; a value stops the visit.
        if isinstance(link, h5py.ExternalLink):
            return f"{name} is an external link to {link.filename}:{link.path}"
        try:
            node = file.get(name) if isinstance(link, h5py.HardLink) else None
            if isinstance(node, h5py.Dataset) and node.is_virtual:
                return f"{name} is a virtual dataset"
            if isinstance(node, h5py.Dataset) and node.external:
                return f"{name} is stored in external files"
        except (KeyError, OSError, RuntimeError, ValueError) as err:
            return f"damaged: {name} cannot be opened ({str(err).splitlines()[0] if str(err) else type(err).__name__})"
        return None

    try:
        problem = file.visititems_links(refusal)
    except (SystemError, KeyError, OSError, RuntimeError) as err:  # libhdf5 failing mid-visit on a damaged header
        problem = f"damaged: its links cannot be listed ({str(err).splitlines()[0] if str(err) else type(err).__name__})"
    if problem is not None and problem.startswith("damaged: "):
        raise ValueError(f"{path} is {problem}")
    if problem is not None:
        raise ValueError(f"{path}: {problem}; a dataset is read from its own file only (allow_external=True reads it)")

"""A policy's settings as one typed tree, and the checked reading of such trees from JSON.

`PolicyConfig` = the method + the observation encoder + the action representation + chunking + the method's head
config. It is what `make_policy` builds, what a checkpoint's `policy.json` stores and what `stochact train` exposes as
`--policy.*` options. `from_json` turns a JSON object into any of these dataclasses, checking every value against its
field's type before anything is built, so a damaged or hostile file is one ValueError naming the field.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from stochact.model.action_bins import ActionConfig
from stochact.model.chunking import ChunkConfig
from stochact.model.encoders import EncoderConfig
from stochact.model.heads import HEADS, HeadConfig, head_class
from stochact.model.spaces import preview

MAX_WIDTH = 2**16
"""Largest integer (layer width, count, step number) a config read from a file may hold."""
MAX_LAYERS = 1024
"""Longest list (layer sizes, an order) a config read from a file may hold."""

Config = TypeVar("Config")


@dataclass
class PolicyConfig:
    """Everything that decides a policy's architecture, grouped by the part it configures."""

    method: str = "autoregressive"
    """The head that models the joint action: one of `stochact.methods()`."""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    """The observation encoder (MLP over the vector entries, a CNN per image, history)."""
    action: ActionConfig = field(default_factory=ActionConfig)
    """How continuous action dimensions reach the head (bins or values)."""
    chunking: ChunkConfig = field(default_factory=ChunkConfig)
    """Action chunks: how many actions each observation predicts and how they are executed."""
    head: HeadConfig = field(default_factory=HeadConfig)
    """The method's own head config (`stochact.model.heads`); the shared fields of a plain `HeadConfig` carry into
    the method's config class."""

    def __post_init__(self) -> None:
        config_class = head_class(self.method).config_class
        if type(self.head) is HeadConfig and config_class is not HeadConfig:
            self.head = config_class(**dataclasses.asdict(self.head))
        if type(self.head) is not config_class:
            raise ValueError(
                f"method {self.method!r} needs a {config_class.__name__}, got a {type(self.head).__name__}"
            )

    @classmethod
    def parts(cls, method: str) -> dict[str, type]:
        """The config class of each part for `method`, by field name."""
        return {"encoder": EncoderConfig, "action": ActionConfig, "chunking": ChunkConfig,
                "head": head_class(method).config_class}


def policy_options(method: str) -> set[str]:
    """The flat option names `make_policy` takes for `method`: the fields of its encoder, action, chunking and head
    configs, each name belonging to exactly one of them."""
    return set(_option_owners(method))


def _option_owners(method: str) -> dict[str, str]:
    owners: dict[str, str] = {}
    for part, config_class in PolicyConfig.parts(method).items():
        for name in (f.name for f in dataclasses.fields(config_class)):
            if name in owners:  # a flat name must say which config it sets
                raise TypeError(f"option {name!r} is a field of both the {owners[name]} and the {part} config")
            owners[name] = part
    return owners


def policy_config(method: str, **options: Any) -> PolicyConfig:
    """The `PolicyConfig` for `method` with flat `options` (e.g. `chunk_size=8`, `num_bins=64`) sorted into the part
    that owns each name; an unknown name or a value of the wrong type is a ValueError naming it."""
    owners = _option_owners(method)
    if unknown := set(options) - set(owners):
        raise ValueError(f"unknown option(s) {sorted(unknown)} for method {method!r}; valid options: {sorted(owners)}")
    parts = {}
    for part, config_class in PolicyConfig.parts(method).items():
        values = {name: value for name, value in options.items() if owners[name] == part}
        check_types(config_class, values, "policy option")
        parts[part] = config_class(**{name: _as_field(value) for name, value in values.items()})
    return PolicyConfig(method=method, **parts)


def to_json(config: Any) -> Any:
    """A config dataclass tree as JSON values (paths as strings, tuples as lists)."""
    if dataclasses.is_dataclass(config):
        return {f.name: to_json(getattr(config, f.name)) for f in dataclasses.fields(config)}
    if isinstance(config, (tuple, list)):
        return [to_json(value) for value in config]
    if isinstance(config, dict):
        return {key: to_json(value) for key, value in config.items()}
    if isinstance(config, Path):
        return str(config)
    return config


def from_json(config_type: type[Config], values: Any, what: str, max_int: int = MAX_WIDTH) -> Config:
    """`config_type` built from a JSON object, nested dataclasses included, every value checked against its
    field's type first (integers at most `max_int`); missing fields take their defaults. `what` names the object
    in errors."""
    if not isinstance(values, dict):
        raise ValueError(f"{what} must be a JSON object, got {preview(values)}")
    if config_type is PolicyConfig:
        return _policy_config_from_json(values, what, min(max_int, MAX_WIDTH))  # an architecture's sizes stay small
    hints = typing.get_type_hints(config_type)
    known = {f.name for f in dataclasses.fields(config_type)}
    if unknown := set(values) - known:
        raise ValueError(f"unknown {what} option(s) {sorted(unknown)}; valid options: {sorted(known)}")
    built, plain = {}, {}
    for name, value in values.items():
        nested = _dataclass_in(hints[name])
        if nested is not None and isinstance(value, dict):
            built[name] = from_json(nested, value, f"{what}.{name}", max_int)
        else:
            plain[name] = value
    check_types(config_type, plain, f"{what} option", max_int)
    try:
        return config_type(**built, **{name: _as_field(value, hints[name]) for name, value in plain.items()})
    except (TypeError, ValueError) as error:
        raise ValueError(f"{what}: {error}") from None


def _policy_config_from_json(values: dict[str, Any], what: str, max_int: int) -> PolicyConfig:
    method = values.get("method", PolicyConfig.method)
    if not isinstance(method, str) or method not in HEADS:
        raise ValueError(f"{what} names unknown method {preview(method)}; known methods: {', '.join(HEADS)}")
    parts = PolicyConfig.parts(method)
    if unknown := set(values) - {"method", *parts}:
        raise ValueError(f"unknown {what} option(s) {sorted(unknown)}; valid options: {sorted({'method', *parts})}")
    return PolicyConfig(
        method=method,
        **{part: from_json(config_class, values[part], f"{what}.{part}", max_int)
           for part, config_class in parts.items() if part in values},
    )


def _dataclass_in(hint: Any) -> type | None:
    """The dataclass a field holds (alone or as `X | None`), else None."""
    candidates = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) else (hint,)
    found = [c for c in candidates if isinstance(c, type) and dataclasses.is_dataclass(c)]
    return found[0] if len(found) == 1 else None


def _as_field(value: Any, hint: Any = None) -> Any:
    """A checked JSON value as the field holds it: lists as tuples, strings as paths where the field is a Path."""
    if isinstance(value, list):
        return tuple(_as_field(v) for v in value)
    if isinstance(value, str) and hint is not None and Path in (hint, *typing.get_args(hint)):
        return Path(value)
    return value


def check_types(config_type: type, values: dict[str, Any], what: str, max_int: int = MAX_WIDTH) -> None:
    """Raise a ValueError naming the first of `values` (fields of `config_type`) whose value does not fit its type
    (integers at most `max_int`)."""
    hints = typing.get_type_hints(config_type)
    for name, value in values.items():
        if not _json_fits(_as_json(value), hints[name], max_int):
            raise ValueError(f"{what} {name} must be {_type_name(hints[name])} (sizes at most {max_int}), got {preview(value)}")


def _as_json(value: Any) -> Any:
    """What Python callers pass as JSON would have it: tuples as lists, numpy scalars as Python numbers."""
    if isinstance(value, (tuple, list)):
        return [_as_json(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value.item() if isinstance(value, np.generic) else value


def _type_name(hint: Any) -> str:
    """A field's type as a reader writes it: `tuple[int, ...]`, not `typing.Tuple[int, ...]`."""
    return str(hint).replace("typing.", "") if typing.get_origin(hint) else getattr(hint, "__name__", str(hint))


def _json_fits(value: Any, hint: Any, max_int: int) -> bool:
    """Whether a JSON value fits a config field's type annotation (ints bounded by `max_int`, floats finite)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_json_fits(value, arg, max_int) for arg in args)
    if origin is typing.Literal:
        return isinstance(value, str) and value in args
    if origin is tuple:
        if not isinstance(value, list) or len(value) > MAX_LAYERS:
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_json_fits(v, args[0], max_int) for v in value)
        return len(value) == len(args) and all(_json_fits(v, arg, max_int) for v, arg in zip(value, args))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool) and abs(value) <= max_int
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if hint is str or hint is Path:
        return isinstance(value, str)
    return False

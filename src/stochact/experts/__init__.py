"""Scripted stochastic demonstrators, one per task, looked up by the env's registered id."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

import gymnasium

from stochact.experts.base import Expert

# env id -> "module:Class", resolved on first use like Gymnasium's entry points.
_EXPERTS: dict[str, str] = {
    "stochact/Reach-v0": "stochact.experts.arm:ReachExpert",
    "stochact/PushPen-v0": "stochact.experts.arm:PushPenExpert",
    "stochact/PickPlace-v0": "stochact.experts.arm:PickPlaceExpert",
    "stochact/DriveStraight-v0": "stochact.experts.car:DriveStraightExpert",
    "stochact/LineFollow-v0": "stochact.experts.car:LineFollowExpert",
    # Gymnasium-Robotics (the `robotics` extra), made as "gymnasium_robotics:FetchPush-v4".
    "FetchPickAndPlace-v4": "stochact.experts.fetch:PickAndPlaceExpert",
    "FetchPush-v4": "stochact.experts.fetch:PushExpert",
}


def make_expert(env: gymnasium.Env, seed: int | None = None, options: Mapping[str, Any] | None = None) -> Expert:
    """The demonstrator for `env`'s task, bound to that env instance, with `options` overriding its settings
    (`Expert.configure`)."""
    env_id = env.spec.id if env.spec is not None else None
    if env_id not in _EXPERTS:
        raise ValueError(f"no demonstrator for env {env_id!r}; known tasks: {', '.join(_EXPERTS)}")
    module_name, class_name = _EXPERTS[env_id].split(":")
    expert_class = getattr(importlib.import_module(module_name), class_name)
    return expert_class(env, seed=seed).configure(options or {})


__all__ = ["Expert", "make_expert"]

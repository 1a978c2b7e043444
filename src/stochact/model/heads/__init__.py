"""Action heads, registered by method name. Adding a method = one file in this package + one line below."""

from __future__ import annotations

from stochact.model.heads.autoregressive import AutoregressiveHead
from stochact.model.heads.base import Head, HeadConfig
from stochact.model.heads.deterministic import DeterministicHead
from stochact.model.heads.diffusion import DiffusionHead
from stochact.model.heads.flow import FlowHead
from stochact.model.heads.gan import GanHead, WganHead
from stochact.model.heads.independent import IndependentHead
from stochact.model.heads.joint import JointHead
from stochact.model.heads.variational import VariationalHead

HEADS: dict[str, type[Head]] = {
    "independent": IndependentHead,
    "autoregressive": AutoregressiveHead,
    "gan": GanHead,
    "wgan": WganHead,
    "variational": VariationalHead,
    "deterministic": DeterministicHead,
    "joint": JointHead,
    "diffusion": DiffusionHead,
    "flow": FlowHead,
}

PAPER_METHODS: tuple[str, ...] = ("independent", "autoregressive", "gan", "variational")


def head_class(method: str) -> type[Head]:
    if method not in HEADS:
        raise ValueError(f"unknown method {method!r}; known methods: {', '.join(HEADS)}")
    return HEADS[method]


__all__ = ["HEADS", "PAPER_METHODS", "Head", "HeadConfig", "head_class"]

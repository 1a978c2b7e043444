"""Action heads, registered by method name. Adding a method = one file in this package + one line below."""

from __future__ import annotations

from stochact.heads.autoregressive import AutoregressiveHead
from stochact.heads.base import Head, HeadConfig
from stochact.heads.deterministic import DeterministicHead
from stochact.heads.diffusion import DiffusionHead
from stochact.heads.flow import FlowHead
from stochact.heads.gan import GanHead, WganHead
from stochact.heads.independent import IndependentHead
from stochact.heads.joint import JointHead
from stochact.heads.variational import VariationalHead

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

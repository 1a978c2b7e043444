"""Two failures a user cannot see in a success rate, checked on the states a trained policy visits:

- Mixture collapse: a Gaussian-mixture dimension whose components have negligible weight except one broad component
  that carries the mass, so sampled values spread over the range where the demonstrations used a few values.
- Off-support actions: the share of the policy's sampled actions that no demonstration near that state took. Near
  means the `neighbours` nearest demonstrated observations (standardised features, images block-averaged as in the
  stochasticity analysis); an action is on the support when its categorical entries equal one neighbour's and its
  continuous entries lie within `tolerance` of that neighbour's (in units of each dimension's demonstrated range).
  With few neighbours a rare mode can be missed, so this over-counts a little: a baseline, not a proof.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from stochact.analysis.features import observation_features
from stochact.data.demonstrations import Demonstrations

NEGLIGIBLE_WEIGHT = 0.01
"""A component whose mixture weight is below this is negligible."""
BROAD_STD = 0.5
"""A component wider than this (in units of the dimension's demonstrated std) is broad."""
OFF_SUPPORT_WARNING = 0.1
"""Share of off-support samples above which `warnings` says so."""


@dataclass(frozen=True)
class DiagnosticsConfig:
    """The visited-state pass of `stochact eval`."""

    episodes: int = 2
    """Policy rollouts whose visited states are checked (seeds seed, seed + 1, ...)."""
    max_states: int = 60
    """States checked at most."""
    samples: int = 32
    """Policy draws per state."""
    neighbours: int = 20
    """Nearest demonstrated observations whose actions make up the support at a state."""
    tolerance: float = 0.05
    """Distance from a demonstrated action, as a fraction of each continuous dimension's range, within which a
    sampled continuous value counts as demonstrated."""

    def __post_init__(self) -> None:
        for name in ("episodes", "max_states", "samples", "neighbours"):
            if getattr(self, name) < 1:
                raise ValueError(f"DiagnosticsConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 < self.tolerance < 1:
            raise ValueError(f"DiagnosticsConfig.tolerance must be in (0, 1), got {self.tolerance}")


@dataclass
class MixtureCollapse:
    """One mixture dimension, averaged over the visited states."""

    dimension: int
    negligible_components: float
    """Mean number of components with weight < NEGLIGIBLE_WEIGHT."""
    components: int
    broad_mass: float
    """Mean weight of the components wider than BROAD_STD."""
    collapsed: bool


@dataclass
class DiagnosticsResult:
    states: int
    off_support_rate: float
    """Share of sampled actions outside the demonstrated support near their state."""
    mixtures: list[MixtureCollapse] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


class DemonstratedSupport:
    """The demonstrations indexed by observation, to ask which actions were taken near a state."""

    def __init__(self, demos: Demonstrations, categorical: np.ndarray, config: DiagnosticsConfig, image_size: int = 8):
        self.config, self.image_size = config, image_size
        features = observation_features(demos.observations, image_size)
        self.mean, self.std = features.mean(0), features.std(0) + 1e-8
        self.features = (features - self.mean) / self.std
        self.actions = np.asarray(demos.actions, dtype=np.float64).reshape(len(demos), -1)
        self.categorical = categorical
        spread = self.actions.max(0) - self.actions.min(0)
        self.scale = np.where(spread > 0, spread, 1.0)

    def off_support(self, observation: Any, samples: np.ndarray) -> float:
        """Share of `samples` (n, D) that no nearby demonstration took."""
        batch = {k: np.asarray(v)[None] for k, v in observation.items()} if isinstance(observation, dict) else np.asarray(observation)[None]
        query = (observation_features(batch, self.image_size)[0] - self.mean) / self.std
        nearest = np.argsort(((self.features - query) ** 2).sum(1))[: self.config.neighbours]
        support = self.actions[nearest]  # (k, D)
        samples = np.asarray(samples, dtype=np.float64).reshape(len(samples), -1)
        same = np.all(samples[:, None, self.categorical] == support[None, :, self.categorical], axis=-1)  # (n, k)
        gap = np.abs(samples[:, None, ~self.categorical] - support[None, :, ~self.categorical]) / self.scale[~self.categorical]
        close = np.all(gap <= self.config.tolerance, axis=-1)
        return float(1.0 - np.mean(np.any(same & close, axis=1)))


def mixture_collapse(policy, observations: list[Any], generator: torch.Generator) -> list[MixtureCollapse]:
    """Collapse figures for each mixture dimension of `policy`'s head at `observations` (its own samples fix the
    other dimensions where the mixture depends on them)."""
    if not observations:
        return []
    batch = _stack(observations)
    with torch.inference_mode():
        features = policy.encoder(policy.observation_tensors(batch))
        actions = policy.head.sample(features, generator)
        params = policy.head.mixture_parameters(features, actions, generator)
    figures = []
    for dimension, p in sorted(params.items()):
        logits, _, log_std = p.chunk(3, dim=-1)
        weights, std = torch.softmax(logits, -1), log_std.exp()
        negligible = float((weights < NEGLIGIBLE_WEIGHT).sum(-1).float().mean())
        broad = float((weights * (std > BROAD_STD)).sum(-1).mean())
        k = weights.shape[1]
        figures.append(MixtureCollapse(dimension, negligible, k, broad, broad > 0.5 and negligible >= (k - 1) / 2))
    return figures


def warnings_for(result: DiagnosticsResult) -> list[str]:
    lines = []
    for m in result.mixtures:
        if m.collapsed:
            lines.append(
                f"warning: the Gaussian mixture of action dimension {m.dimension} has collapsed: "
                f"{m.negligible_components:.1f} of {m.components} components have negligible weight and broad ones "
                f"carry {m.broad_mass:.0%} of the mass, so sampled values spread where the demonstrations did not go; "
                "bin the dimension (continuous='bins') instead"
            )
    if result.off_support_rate > OFF_SUPPORT_WARNING:
        lines.append(
            f"warning: {result.off_support_rate:.0%} of the policy's sampled actions on the states it visits were never "
            "taken near those states in the demonstrations (combinations or values no demonstrator made)"
        )
    return lines


def _stack(observations: list[Any]) -> Any:
    if isinstance(observations[0], dict):
        return {k: np.stack([np.asarray(o[k]) for o in observations]) for k in observations[0]}
    return np.stack([np.asarray(o) for o in observations])


def diagnose(
    policy,
    env_name: str,
    env_kwargs: dict[str, Any],
    demos: Demonstrations,
    seed: int = 0,
    config: DiagnosticsConfig = DiagnosticsConfig(),
) -> DiagnosticsResult:
    """Roll `policy` out in `env_name` and check, at the states it visits, its mixtures and its actions' support."""
    from stochact.data.collect import env_action, make_env

    support = DemonstratedSupport(demos, policy.action_spec.categorical_mask, config)
    generator = torch.Generator().manual_seed(seed + 3)
    visited, off_support = [], []
    env = make_env(env_name, env_kwargs)
    try:
        for i in range(config.episodes):
            obs, _ = env.reset(seed=seed + i)
            while len(visited) < config.max_states:
                samples = np.asarray(policy.sample_many(obs, config.samples, generator=generator))
                visited.append(obs)
                off_support.append(support.off_support(obs, samples))
                obs, _, terminated, truncated, _ = env.step(env_action(samples.reshape(config.samples, -1)[0], env.action_space))
                if terminated or truncated:
                    break
    finally:
        env.close()
    result = DiagnosticsResult(len(visited), float(np.mean(off_support)), mixture_collapse(policy, visited, generator))
    result.warnings = warnings_for(result)
    return result

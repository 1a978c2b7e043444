"""The visited-state diagnostics: a collapsed mixture and off-support sampling are reported, healthy ones are not."""

import numpy as np
import torch
from gymnasium import spaces

import stochact
from stochact.analysis.diagnostics import DemonstratedSupport, DiagnosticsConfig, DiagnosticsResult, mixture_collapse, warnings_for
from stochact.data.synthetic import obstacle

SMALL = {"hidden_sizes": (32,), "trunk_sizes": (32,), "feature_dim": 16}


def mixture_policy(weights: list[float], log_stds: list[float]):
    policy = stochact.make_policy("independent", spaces.Box(-1, 1, (2,), np.float32), spaces.Box(-1, 1, (1,), np.float32),
                                  continuous="values", **SMALL)
    last = policy.head.distribution.net[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([*np.log(weights), -1.0, 0.0, 0.5, 1.0, *log_stds], dtype=torch.float32))
    return policy


def test_a_broad_component_carrying_the_mass_is_reported_as_collapse():
    observations = [np.zeros(2, np.float32)] * 5
    generator = torch.Generator().manual_seed(0)
    collapsed = mixture_collapse(mixture_policy([0.001, 0.001, 0.001, 0.997], [-6, -6, -6, -0.3]), observations, generator)
    healthy = mixture_collapse(mixture_policy([0.25] * 4, [-2.5] * 4), observations, generator)
    assert collapsed[0].collapsed and collapsed[0].negligible_components == 3 and collapsed[0].broad_mass > 0.9
    assert not healthy[0].collapsed and healthy[0].negligible_components == 0
    warning = warnings_for(DiagnosticsResult(5, 0.0, collapsed))
    assert len(warning) == 1 and "dimension 0 has collapsed" in warning[0]
    assert warnings_for(DiagnosticsResult(5, 0.0, healthy)) == []


def test_independent_sampling_is_off_the_demonstrated_support_and_the_expert_is_not():
    problem = obstacle(num_samples=2000)
    support = DemonstratedSupport(problem.demonstrations, np.array([True, True]), DiagnosticsConfig())
    facing = problem.probes[problem.probes.sum(1) < 0.85][:5]
    rng = np.random.default_rng(0)
    expert = [support.off_support(o, problem.draw(np.repeat(o[None], 64, 0), rng)) for o in facing]
    mixed = [support.off_support(o, rng.integers(1, 3, size=(64, 2))) for o in facing]  # RIGHT/DOWN/HOLD mixed freely
    assert max(expert) == 0.0
    assert np.mean(mixed) > 0.3
    assert "never taken near those states" in warnings_for(DiagnosticsResult(5, float(np.mean(mixed)), []))[0]

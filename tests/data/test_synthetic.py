"""The issue's headline check: on problems with a known p(a|o), joint models reproduce it and independent sampling
emits combinations no expert made. Training budgets are small so the whole file runs in about a minute."""

import functools

import pytest

import stochact
from stochact.data.synthetic import DIAGONAL, DOWN, RIGHT, matched_motors, obstacle, xor

pytestmark = pytest.mark.slow  # trains heads to convergence or starts processes: the slow tier

STEPS = 1500
STEPS_FOR = {"wgan": 500}  # five critic updates with a gradient penalty per step; its figures are only reported
PROBLEMS = {"obstacle": obstacle, "matched_motors": matched_motors, "xor": xor}


@functools.cache
def fidelity(problem_name: str, method: str, **overrides) -> dict[str, float]:
    problem = PROBLEMS[problem_name]()
    policy = stochact.make_policy(method, problem.observation_space, problem.action_space, **overrides)
    stochact.train(policy, problem.demonstrations, steps=STEPS_FOR.get(method, STEPS), batch_size=64, seed=0, progress=False)
    result = problem.measure(policy, samples_per_probe=400)
    print(problem_name, method, result)
    return result


def test_ground_truth_matches_the_demonstrations():
    problem = obstacle(num_samples=4000)
    obs, actions = problem.demonstrations.observations, problem.demonstrations.actions
    facing = obs.sum(axis=1) < 1
    rows = {tuple(a) for a in actions[facing]}
    assert rows == {RIGHT, DOWN}
    assert {tuple(a) for a in actions[~facing]} == {DIAGONAL}
    assert abs((actions[facing] == RIGHT).all(axis=1).mean() - 0.5) < 0.03


def test_independent_sampling_emits_combinations_no_expert_made():
    assert fidelity("obstacle", "independent")["off_support"] >= 0.15
    assert fidelity("xor", "independent")["off_support"] >= 0.35
    assert fidelity("matched_motors", "independent")["off_support"] >= 0.4


@pytest.mark.parametrize("method", ["autoregressive", "variational", "joint"])
def test_joint_models_reproduce_the_obstacle_modes(method):
    result = fidelity("obstacle", method)
    assert result["tv"] <= 0.05
    assert result["off_support"] <= 0.02


@pytest.mark.parametrize("method, overrides", [("autoregressive", {}), ("joint", {}),
                                               ("variational", {"estimator": "gumbel"})])
def test_joint_models_capture_a_three_way_dependence(method, overrides):
    # 400 draws over 4 outcomes leave a TV of ~0.03 from sampling noise alone. The variational head's default exact
    # estimator does not (TV 0.49; docs/results/README.md, "The variational head's defaults"): with no pairwise
    # dependence its gradients give the latent values no first-order reason to split, where the Gumbel estimate's
    # noise breaks the symmetry.
    result = fidelity("xor", method, **overrides)
    assert result["tv"] <= 0.1
    assert result["off_support"] <= 0.02


@pytest.mark.parametrize("method", ["autoregressive", "variational"])
def test_joint_models_stay_on_the_matched_motor_curve(method):
    # Measured: 0.03% (autoregressive) and 0% (variational) of the draws off this binned curve. The variational
    # head's factorised decoder (the paper's, `decoder="factorized"`) leaves 36% off it at this budget.
    independent = fidelity("matched_motors", "independent")
    result = fidelity("matched_motors", method)
    assert result["off_support"] <= 0.05
    assert result["energy_distance"] <= independent["energy_distance"]


@pytest.mark.parametrize("method", ["gan", "wgan"])
def test_gan_figures_are_reported(method, capsys):
    # No bound: GANs may collapse modes, and exposing that is the point. The figures must still be well defined.
    result = fidelity("obstacle", method)
    assert 0.0 <= result["tv"] <= 1.0 and 0.0 <= result["off_support"] <= 1.0


def test_deterministic_baseline_cannot_represent_two_modes():
    result = fidelity("obstacle", "deterministic")
    assert result["tv"] >= 0.2  # always the same action where the expert splits 50/50

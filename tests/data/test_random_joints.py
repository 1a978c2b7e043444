"""Heads measured on random ground-truth joints rather than hand-picked ones (the benchmark runs 20 of each kind:
benchmarks/bench_random_joints.py); CI runs a few with the benchmark's budget."""

import functools

import numpy as np
import pytest

import stochact
from stochact.data.random_joints import independent_off_support, random_categorical_joint, random_continuous_joint

pytestmark = pytest.mark.slow  # trains heads to convergence or starts processes: the slow tier

STEPS = 2000
CATEGORICAL_SEEDS = (0, 3)  # problems whose modes differ in more than one dimension (independent fails on them)
CONTINUOUS_SEEDS = (1,)


@functools.cache
def measured(kind: str, seed: int, method: str, bin_offsets: bool = False, **overrides) -> dict[str, float]:
    problem = random_categorical_joint(seed) if kind == "categorical" else random_continuous_joint(seed)
    policy = stochact.make_policy(
        method, problem.observation_space, problem.action_space, seed=0, bin_offsets=bin_offsets, **overrides
    )
    stochact.train(policy, problem.demonstrations, steps=STEPS, batch_size=128, seed=0, progress=False)
    result = problem.measure(policy, samples_per_probe=2000)
    print(kind, seed, method, result)
    return result


def test_random_categorical_joints_are_valid_distributions():
    for seed in range(10):
        problem = random_categorical_joint(seed)
        for probe in problem.probes:
            table = problem.distribution(probe)
            assert 1 <= len(table) <= 4 and sum(table.values()) == pytest.approx(1.0)
            assert all(problem.action_space.contains(np.array(a)) for a in table)
    problem = random_categorical_joint(0)
    facing = problem.demonstrations.observations.argmax(1) == 0
    seen = {tuple(a) for a in problem.demonstrations.actions[facing]}
    assert seen == set(problem.distribution(problem.probes[0]))


def test_independent_off_support_is_the_product_of_marginals_outside_the_support():
    assert independent_off_support({(0, 1): 0.5, (1, 0): 0.5}) == pytest.approx(0.5)  # the obstacle's modes
    assert independent_off_support({(0, 0): 0.5, (0, 1): 0.5}) == pytest.approx(0.0)  # they differ in one dimension


def test_random_continuous_joints_keep_their_components_apart():
    problem = random_continuous_joint(0, action_dim=3)
    draws = problem.draw(np.repeat(problem.probes[:1], 500, axis=0), np.random.default_rng(0))
    assert draws.shape == (500, 3) and problem.action_space.contains(draws[0])


@pytest.mark.parametrize("seed", CATEGORICAL_SEEDS)
@pytest.mark.parametrize("method", ["autoregressive", "variational", "joint"])
def test_joint_models_fit_random_categorical_joints(method, seed):
    assert measured("categorical", seed, method)["tv_max"] <= 0.08


def test_annealing_lets_the_variational_head_fit_a_joint_the_plain_exact_objective_misses():
    # Problem 10: without annealing a latent value is starved before it finds a mode (TV 0.14 at this budget).
    assert measured("categorical", 10, "variational")["tv_max"] <= 0.08
    assert measured("categorical", 10, "variational", annealing=0.0)["tv_max"] > 0.08


@pytest.mark.parametrize("seed", CATEGORICAL_SEEDS)
def test_independent_sampling_leaves_the_support_of_random_joints(seed):
    problem = random_categorical_joint(seed)
    truth = max(independent_off_support(problem.distribution(p)) for p in problem.probes)
    assert truth > 0.3
    assert measured("categorical", seed, "independent")["off_support_max"] >= truth - 0.1


@pytest.mark.parametrize("seed", CONTINUOUS_SEEDS)
def test_autoregressive_with_bin_offsets_fits_random_continuous_joints(seed):
    # Without offsets the bins' quantisation alone puts a few percent of samples past the 0.05 tolerance.
    result = measured("continuous", seed, "autoregressive", bin_offsets=True)
    assert result["off_support"] <= 0.03
    assert result["energy_distance_max"] <= 0.01


@pytest.mark.parametrize("seed", CONTINUOUS_SEEDS)
def test_variational_fits_random_continuous_joints_as_closely_as_autoregressive(seed):
    # Its default decoder for continuous actions is autoregressive within each latent value; the factorised one
    # (the paper's) approximates thin diagonal lines by boxes. Measured: 3.0% off-support (factorised 5.8%), energy
    # distance 0.003 at worst; the bound leaves a margin for float rounding across platforms.
    result = measured("continuous", seed, "variational")
    assert result["off_support"] <= 0.045
    assert result["energy_distance_max"] <= 0.01
    factorized = measured("continuous", seed, "variational", decoder="factorized")
    assert factorized["off_support"] > result["off_support"]

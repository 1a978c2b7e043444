"""Stochasticity analysis on synthetic data whose answers are known."""

from __future__ import annotations

import json

import numpy as np
import pytest
from gymnasium import spaces

from stochact import Demonstrations
from stochact.analysis.stochasticity import AnalysisConfig, analyze, neighbourhoods
from stochact.data import synthetic

RNG_SEED = 0
FAST = AnalysisConfig(shuffles=19, likelihood=None)  # the neighbour test alone; the model test: test_doctor.py


def _grid_obs(n, rng):
    return rng.integers(0, 5, (n, 2)).astype(np.float32)  # 25 discrete states: exact-match neighbourhoods


def test_deterministic_demonstrations_are_not_stochastic():
    rng = np.random.default_rng(RNG_SEED)
    obs = _grid_obs(1000, rng)
    actions = np.stack([obs[:, 0] % 3, obs[:, 1] > 2], axis=1).astype(np.int64)
    report = analyze(Demonstrations(obs, actions), config=FAST)
    assert "exact match" in report.neighbourhood_rule
    assert not report.stochastic and report.disagreement == 0.0 and report.conditional_entropy == 0.0
    assert report.independence_violated is False
    assert report.action_entropy > 1.0  # the actions vary, but only with the observation
    assert report.verdict.startswith("stochastic given the observation: no")


def test_independent_stochastic_dimensions_keep_independence():
    rng = np.random.default_rng(RNG_SEED)
    obs = _grid_obs(1500, rng)
    actions = rng.integers(0, 3, (1500, 2))
    report = analyze(Demonstrations(obs, actions), config=FAST)
    assert report.stochastic and report.disagreement == pytest.approx(1 - 1 / 9, abs=0.03)
    assert report.conditional_entropy == pytest.approx(2 * np.log(3), abs=0.1)
    assert report.independence_violated is False
    assert abs(report.pairs[0].mi.excess) < 0.01  # plug-in MI is positive; the shuffle null removes it
    assert report.pairs[0].mi.value > 0


def test_correlated_modes_violate_independence():
    rng = np.random.default_rng(RNG_SEED)
    obs = _grid_obs(1000, rng)
    actions = np.where(rng.random(1000)[:, None] < 0.5, [[2, 1]], [[1, 2]])  # (RIGHT, HOLD) or (HOLD, DOWN)
    report = analyze(Demonstrations(obs, actions), action_names=["x", "y"], config=FAST)
    assert report.stochastic and report.independence_violated
    assert report.pairs[0].mi.value == pytest.approx(np.log(2), abs=0.02)
    assert report.pairs[0].mi.p_value <= 0.05
    assert "independence: violated" in report.verdict and "x-y: MI=0.6" in report.verdict


def test_continuous_observations_deterministic_boundaries_versus_label_noise():
    rng = np.random.default_rng(RNG_SEED)
    obs = rng.normal(size=(1500, 3))  # kNN neighbourhoods; the third feature is irrelevant
    clean = np.stack([obs[:, 0] > 0, obs[:, 1] > 0.5], axis=1).astype(np.int64)
    noisy = clean.copy()
    noisy[:, 0] ^= rng.random(1500) < 0.05  # true same-state disagreement 2 * 0.05 * 0.95 = 0.095
    clean_report = analyze(Demonstrations(obs, clean), config=FAST)
    noisy_report = analyze(Demonstrations(obs, noisy), config=FAST)
    assert "nearest neighbours" in clean_report.neighbourhood_rule
    assert clean_report.conditional_entropy > 0.1  # plug-in H(a|o) smooths over the decision boundaries...
    assert not clean_report.stochastic and clean_report.disagreement < 0.02  # ...the zero-distance extrapolation does not
    assert noisy_report.stochastic and noisy_report.disagreement == pytest.approx(0.095, abs=0.03)


def test_continuous_actions_smooth_policy_versus_matched_motors():
    rng = np.random.default_rng(RNG_SEED)
    obs = rng.normal(size=(1500, 3))
    smooth = 1 / (1 + np.exp(-obs[:, :2]))
    report = analyze(Demonstrations(obs, smooth.astype(np.float32)), config=FAST)
    assert not report.stochastic and report.independence_violated is False

    problem = synthetic.matched_motors(num_samples=1500)
    report = analyze(problem.demonstrations, action_space=problem.action_space, config=FAST)
    assert report.stochastic and report.independence_violated


def test_xor_dependence_is_found_by_the_total_correlation_only():
    problem = synthetic.xor(num_samples=1500)
    report = analyze(problem.demonstrations, action_space=problem.action_space, config=FAST)
    assert report.stochastic and report.independence_violated
    assert report.total_correlation.dependent
    assert report.total_correlation.excess > 0.3  # the true TC is log 2
    assert max(p.mi.excess for p in report.pairs) < 0.05  # every pair alone looks independent


def test_image_observations_and_written_outputs(tmp_path):
    rng = np.random.default_rng(RNG_SEED)
    n = 400
    state = rng.integers(0, 4, n)
    images = np.zeros((n, 32, 32, 3), np.uint8)
    for i, s in enumerate(state):  # a bright square whose place encodes the state
        images[i, 8 * s : 8 * s + 8, :8] = 255
    observations = {"image": images, "ee_pos": np.zeros((n, 3), np.float32)}
    modes = rng.random(n) < 0.5
    actions = np.stack([np.where(modes, 2, 1), np.where(modes, 1, 2), state % 2, np.zeros(n)], axis=1).astype(np.int64)
    space = spaces.MultiDiscrete([3, 3, 3, 2])
    report = analyze(Demonstrations(observations, actions), tmp_path / "out", action_space=space, config=FAST)
    assert report.stochastic and report.independence_violated
    assert [(p.i, p.j) for p in report.pairs if p.mi.dependent] == [(0, 1)]
    assert len(report.figures) == 4 and all(open(f, "rb").read(8) == b"\x89PNG\r\n\x1a\n" for f in report.figures)
    saved = json.loads((tmp_path / "out" / "stochasticity.json").read_text())
    assert saved["verdict"] == report.verdict and saved["samples"] == n


def test_single_dimension_and_bad_inputs():
    rng = np.random.default_rng(RNG_SEED)
    obs = _grid_obs(200, rng)
    report = analyze(Demonstrations(obs, rng.integers(0, 2, (200, 1))), config=FAST)
    assert report.independence_violated is None and "not applicable" in report.verdict
    with pytest.raises(ValueError, match="action space"):
        analyze(Demonstrations(obs, rng.integers(0, 2, (200, 2))), action_space=spaces.MultiDiscrete([2, 2, 2]))
    with pytest.raises(ValueError, match="AnalysisConfig.k"):
        AnalysisConfig(k=0)


def test_stochasticity_confined_to_one_state_in_twenty_is_found():
    # Each demonstration walks the same track; at the halfway point it goes up or down (50/50), elsewhere
    # always forward: the average same-state disagreement is 0.5 / 20.
    rng = np.random.default_rng(RNG_SEED)
    steps, demos = 20, 30
    obs = np.tile(np.arange(steps, dtype=np.float64), demos)[:, None] + rng.normal(0, 0.01, (steps * demos, 1))
    actions = np.ones((steps * demos, 2), np.int64)  # (forward, vertical), 1 = forward / level
    fork = np.arange(demos) * steps + steps // 2
    actions[fork, 0] = 0
    actions[fork, 1] = np.where(rng.random(demos) < 0.5, 2, 0)
    episodes = np.repeat(np.arange(demos), steps)
    report = analyze(Demonstrations(obs, actions), episode_index=episodes, config=FAST)
    assert report.stochastic and report.disagreement == pytest.approx(0.5 / steps, abs=0.01)
    with pytest.raises(ValueError, match="episode_index has 3 entries"):
        analyze(Demonstrations(obs, actions), episode_index=np.zeros(3))


def test_knn_neighbours_come_from_other_demonstrations():
    rng = np.random.default_rng(RNG_SEED)
    features = rng.normal(size=(300, 2))
    episodes = np.repeat(np.arange(10), 30)
    groups, members, _, _, _, distances = neighbourhoods(features, FAST, rng, episodes)
    members = members.reshape(distances.shape)  # (centres, k + 1), centre first
    assert (episodes[members[:, 1:]] != episodes[members[:, :1]]).all()
    assert (np.diff(distances, axis=1) >= 0).all() and (distances[:, 0] == 0).all()


def test_few_valued_continuous_dimensions_are_pointed_out():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(300, 2)).astype(np.float32)
    keys = rng.choice(np.array([-1.0, -0.3, 0.0, 0.3, 1.0], np.float32), size=300)
    actions = np.stack([keys, rng.uniform(-1, 1, 300).astype(np.float32)], axis=1)
    space = spaces.Box(-1, 1, (2,), np.float32)
    report = analyze(Demonstrations(obs, actions), action_space=space)
    assert "continuous dimensions on few values: a0 (5);" in report.verdict
    assert "a1" not in report.verdict.splitlines()[-1]

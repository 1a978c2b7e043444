"""The dataset doctor on camera-like observations: the feature space chosen by measurement, the model-based test
and the three answers, on synthetic data whose answers are known."""

from __future__ import annotations

import json

import numpy as np
import pytest
from gymnasium import spaces

from stochact import Demonstrations
from stochact.analysis.advice import recommendation
from stochact.analysis.features import candidate_spaces
from stochact.analysis.likelihood_gap import LikelihoodGap, LikelihoodGapConfig, likelihood_gap
from stochact.analysis.page import headline
from stochact.analysis.stochasticity import AnalysisConfig, _answers, analyze
from stochact.data.collect import run_expert_episode
from stochact.data.random_joints import random_categorical_joint
from stochact.envs.trust import make_env
from stochact.experts import make_expert

FAST = AnalysisConfig(shuffles=19, likelihood=LikelihoodGapConfig(steps=150, resamples=300))
SPACE = spaces.MultiDiscrete([3, 3])


def _track(episodes: int, steps: int, seed: int, correlated: bool):
    """Each episode walks a 1-D track (its position the `pos` entry); at every fifth step it forks. The camera is
    a noisy frame whose pixels say nothing about the position, so the pixels swamp it in raw observation space.
    Correlated forks take (RIGHT, HOLD) or (HOLD, DOWN); uncorrelated ones each dimension on its own."""
    rng = np.random.default_rng(seed)
    n = episodes * steps
    position = np.tile(np.arange(steps, dtype=np.float32), episodes) + rng.normal(0, 0.05, n).astype(np.float32)
    frames = rng.integers(0, 256, (n, 16, 16, 3)).astype(np.uint8)
    fork = np.tile(np.arange(steps) % 5 == 0, episodes)
    actions = np.ones((n, 2), np.int64)  # (forward, vertical) = (1, 1) off the forks
    if correlated:
        right = rng.random(n) < 0.5
        actions[fork] = np.where(right[fork, None], [[2, 1]], [[1, 2]])
    else:
        actions[fork] = rng.integers(0, 3, (int(fork.sum()), 2))
    observations = {"image": frames, "pos": position[:, None]}
    return Demonstrations(observations, actions), np.repeat(np.arange(episodes), steps)


def test_candidate_spaces_balance_an_image_against_a_vector():
    demos, _ = _track(4, 20, 0, correlated=True)
    names = {s.name: s.features for s in candidate_spaces(demos.observations, image_size=8, image_components=4)}
    assert list(names) == ["all entries", "balanced entries", "non-image entries", "image components (4 per image)"]
    assert names["all entries"].shape[1] == 8 * 8 * 3 + 1  # the position is one column of 193
    assert names["non-image entries"].shape[1] == 1
    balanced = names["balanced entries"]
    assert balanced[:, -1].var() == pytest.approx(balanced[:, :-1].var(axis=0).sum(), rel=1e-6)  # equal weight


def test_noisy_pixels_do_not_hide_correlated_choices():
    demos, episodes = _track(20, 30, 0, correlated=True)
    report = analyze(demos, action_space=SPACE, episode_index=episodes, config=FAST)
    assert report.feature_space in ("non-image entries", "balanced entries")
    assert report.feature_agreement[report.feature_space] > report.feature_agreement["all entries"] + 0.1
    assert report.stochastic_answer == "yes" and report.independence_answer == "violated"
    assert report.likelihood_gap.low > FAST.gap_margin  # the joint is worth something on held-out episodes
    assert f"in {report.feature_space} (chosen by neighbours' action agreement" in report.verdict
    assert "model-based test: the joint head's held-out gain +" in report.verdict
    saved = json.loads(report.to_json())
    assert saved["likelihood_gap"]["episodes"] == 20 and saved["stochastic_answer"] == "yes"


def test_independent_choices_hold_and_deterministic_actions_are_not_stochastic():
    demos, episodes = _track(20, 30, 1, correlated=False)
    report = analyze(demos, action_space=SPACE, episode_index=episodes, config=FAST)
    assert report.stochastic_answer == "yes" and report.independence_answer != "violated"
    assert not report.total_correlation.dependent
    # The brief MLP does not resolve every fork from the position, and its mixture of "always forward" with the
    # fork's independent draws is dependent: the gain is its confusion, which must not read as "violated".
    if report.likelihood_gap.low > FAST.gap_margin:
        assert report.independence_answer == "cannot tell" and "does not tell apart" in report.undecided

    steps = np.tile(np.arange(30), 20)
    deterministic = Demonstrations(demos.observations, np.stack([steps % 3, (steps // 3) % 3], axis=1))
    report = analyze(deterministic, action_space=SPACE, episode_index=episodes, config=FAST)
    assert report.stochastic_answer == "no" and report.independence_answer == "holds"


def test_a_borderline_statistic_says_cannot_tell_with_the_episodes_that_would_help():
    # One fork in 40 steps, 50/50: a disagreement of 0.5 / 40 = 0.0125 against the threshold 0.01, in 6 episodes.
    rng = np.random.default_rng(3)
    episodes, steps = 6, 40
    obs = np.tile(np.arange(steps, dtype=np.float64), episodes)[:, None] + rng.normal(0, 0.01, (episodes * steps, 1))
    actions = np.ones((episodes * steps, 2), np.int64)
    actions[np.arange(episodes) * steps + steps // 2, 1] = np.where(rng.random(episodes) < 0.5, 2, 0)
    config = AnalysisConfig(shuffles=19, likelihood=None)
    report = analyze(Demonstrations(obs, actions), episode_index=np.repeat(np.arange(episodes), steps), config=config)
    low, high = report.disagreement_interval
    assert low <= config.disagreement_threshold < high
    assert report.stochastic_answer == "cannot tell" and not report.stochastic and report.independence_violated is None
    assert "straddles the threshold 0.01 (with 6 episodes;" in report.undecided and "would likely settle it" in report.undecided
    assert "cannot tell:" in report.verdict and "model-based test: skipped" in report.verdict
    assert headline(report).startswith("This data cannot tell whether the demonstrations are stochastic")


def test_likelihood_gap_needs_two_episodes_and_checks_its_config():
    demos, episodes = _track(2, 10, 0, correlated=True)
    features = demos.observations["pos"]
    assert likelihood_gap(features, demos.actions, SPACE, np.zeros(len(features), np.int64)) is None
    with pytest.raises(ValueError, match="LikelihoodGapConfig.folds must be >= 2"):
        LikelihoodGapConfig(folds=1)
    with pytest.raises(ValueError, match="AnalysisConfig needs 0 < level < 1"):
        AnalysisConfig(level=1.5)


def test_an_entry_that_copies_the_previous_action_is_named_with_the_ignore_option():
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (400, 2)).astype(np.float32)
    episodes = np.repeat(np.arange(10), 40)
    velocity = np.roll(actions, 1, axis=0) * 0.5 + rng.normal(0, 0.01, (400, 2))  # last step's command, as moved
    observations = {"pos": rng.normal(size=(400, 3)).astype(np.float32), "vel": velocity.astype(np.float32)}
    config = AnalysisConfig(shuffles=19, likelihood=None)
    report = analyze(Demonstrations(observations, actions), episode_index=episodes, config=config)
    assert report.copycat == ["vel[0:1]", "vel[1:2]"]
    assert '--policy.encoder.ignore "vel[0:1]" "vel[1:2]"' in report.verdict
    assert report.recommendation.startswith("method: independent")
    report = analyze(Demonstrations({"pos": observations["pos"]}, actions), episode_index=episodes, config=config)
    assert report.copycat == [] and "copycat" not in report.verdict


def test_neighbour_dependence_that_the_joint_head_cannot_use_is_cannot_tell():
    def gap(low, high):
        return LikelihoodGap((low + high) / 2, low, high, 0.9, 1.0, 1.0, 15, 1500, 200)

    config = AnalysisConfig()
    decided = dict(disagreement=0.5, interval=(0.4, 0.6), dependent=True, dims=4, episodes=15, config=config, agreement=0.3)
    assert _answers(gap=gap(-0.05, 0.2), **decided)[:2] == ("yes", "violated")  # a straddling gap: no contradiction
    stochastic, independence, why = _answers(gap=gap(-0.19, -0.14), **decided)
    assert (stochastic, independence) == ("yes", "cannot tell")
    assert "the joint head is worse than the independent one on held-out episodes ([-0.190, -0.140] nats" in why
    assert _answers(gap=gap(-0.19, -0.14), **{**decided, "dependent": False})[:2] == ("yes", "holds")


def test_the_recommendation_follows_the_answers():
    assert recommendation("no", "holds", True, False).startswith("method: deterministic")
    assert recommendation("yes", "violated", False, False).startswith("method: autoregressive (the dimensions depend")
    assert recommendation("yes", "cannot tell", False, False).startswith("method: autoregressive (dependence cannot")
    both = recommendation("yes", "holds", smooth=True, few_valued=True)
    assert both.endswith("continuous='auto' (the default): a Gaussian mixture over the smooth dimensions' values, "
                         "exact bins on the few-valued ones")
    smooth = recommendation("yes", "violated", smooth=True, few_valued=False)
    assert smooth.startswith("method: flow (smooth continuous") and smooth.endswith("smooth dimensions' values")
    assert recommendation("yes", "violated", smooth=False, few_valued=True).startswith("method: autoregressive")
    assert "continuous" not in recommendation("yes", "violated", smooth=False, few_valued=False)


def test_the_doctor_tells_smooth_dimensions_from_few_valued_ones():
    rng = np.random.default_rng(0)
    obs = rng.choice([0.0, 1.0], size=(600, 1)).astype(np.float32)
    sign = rng.choice([-1.0, 1.0], 600)
    smooth = np.clip(0.5 * obs[:, 0] + 0.3 * sign + 0.01 * rng.normal(size=600), -1, 1)  # a proportional controller's
    gripper = np.where(sign > 0, 1.0, -1.0)  # two values, tied to the smooth dimension's mode
    report = analyze(Demonstrations(obs, np.stack([smooth, gripper], 1).astype(np.float32)),
                     action_space=spaces.Box(-1, 1, (2,), np.float32))
    assert report.stochastic_answer == "yes"
    assert report.recommendation.startswith("method: flow")
    assert report.recommendation.endswith("a Gaussian mixture over the smooth dimensions' values, exact bins on the "
                                          "few-valued ones")


def _bench():
    """benchmarks/bench_doctor.py as a module: its truth and its cases are what the tests check."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[2] / "benchmarks" / "bench_doctor.py"
    spec = importlib.util.spec_from_file_location("bench_doctor", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_independent_random_joints_are_stochastic_products_and_the_default_is_unchanged():
    bench = _bench()
    for seed in range(10):
        problem = random_categorical_joint(seed, num_samples=200, independent=True)
        assert problem.name == f"categorical_product_{seed}"
        for probe in problem.probes:
            table = problem.distribution(probe)
            assert sum(table.values()) == pytest.approx(1.0) and len(table) >= 2 and bench._is_product(table)
    dependent = random_categorical_joint(0, num_samples=200)
    assert dependent.name == "categorical_joint_0"
    assert not all(bench._is_product(dependent.distribution(p)) for p in dependent.probes)
    with pytest.raises(ValueError, match="needs a dimension with >= 2 categories, got nvec=\\(1, 1\\)"):
        random_categorical_joint(0, nvec=(1, 1), independent=True)


def test_truth_from_exact_tables_and_from_draws():
    bench = _bench()
    rng = np.random.default_rng(0)
    product = {(0, 0): 0.25, (0, 1): 0.25, (1, 0): 0.25, (1, 1): 0.25}
    mixture = {(0, 0): 0.5, (1, 1): 0.5}
    truth = bench.truth_from_notes([{(0, 0): 1.0}, product, product], rng)
    assert (truth["stochastic"], truth["independence"], truth["stochastic_share"]) == ("yes", "holds", 0.6667)
    assert bench.truth_from_notes([{(1, 0): 1.0}] * 3, rng)["stochastic"] == "no"
    assert bench.truth_from_notes([mixture, {(0, 0): 1.0}], rng)["independence"] == "violated"
    # Continuous draws: independent per-axis noise holds; a shared speed (the car's matched triggers) is violated.
    independent = [rng.normal(size=(2 * bench.TRUTH_DRAWS, 2)) for _ in range(20)]
    assert bench.truth_from_notes(independent, rng)["independence"] == "holds"
    speed = [rng.uniform(0.2, 0.4, (2 * bench.TRUTH_DRAWS, 1)) + rng.normal(0, 0.01, (2 * bench.TRUTH_DRAWS, 2))
             for _ in range(20)]
    truth = bench.truth_from_notes(speed, rng)
    assert truth["independence"] == "violated" and truth["dependent_share"] > 0.5


def test_the_witness_notes_the_distribution_without_changing_the_demonstration():
    bench = _bench()
    env = make_env("stochact/Reach-v0", {"obs_mode": "state"})
    plain = run_expert_episode(env, 3)[1]
    notes: list = []
    witnessed = run_expert_episode(env, 3, lambda e, s: bench._Witness(make_expert(e, s), notes, 7))[1]
    env.close()
    assert np.array_equal(plain, witnessed) and len(notes) == len(plain)
    assert all(isinstance(t, dict) and sum(t.values()) == pytest.approx(1.0) for t in notes)


@pytest.mark.slow
def test_random_joints_drawn_as_images_get_the_truth():
    """A few of the benchmark's random problems, dependent and independent (benchmarks/bench_doctor.py runs 20 each)."""
    bench = _bench()
    for independent in (False, True):
        results = [bench.run_case(case) for case in bench.random_cases(3, independent=independent)]
        assert all(r["result"] != "wrong" for r in results), results
        assert sum(r["result"] == "correct" for r in results) >= 2, results


@pytest.mark.slow
def test_every_task_from_pixels_and_from_state_gets_the_truth(tmp_path):
    """Our five tasks with the reproduction's demonstration counts, from the camera and from state (the car's sensors
    as they are and drawn as an image), against their demonstrators' distributions at the visited states: never a
    confident wrong answer, and a "cannot tell" only where the observation shows nothing (DriveStraight's sensors
    never light while it drives straight)."""
    bench = _bench()
    results = [bench.run_case(case) for case in bench.task_cases(tmp_path, names=set(bench.TASKS))]
    assert len(results) == 10
    assert all(r["result"] != "wrong" for r in results), results
    undecided = {(r["case"], r["observation"]) for r in results if r["result"] != "correct"}
    assert undecided <= {("DriveStraight", "image")}, results

"""Judging success in every convention the ecosystem uses, failures in the env's own terms, time limits."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from stochact.data.collect import collect
from stochact.data.hdf5 import load_demonstrations
from stochact.evaluation.evaluate import EvalResult, evaluate
from stochact.evaluation.success import JudgeSuccess, Judgement, SuccessConfig, as_success, judgement_in
from tests.success_envs import GOAL, LIMIT, CorridorPolicy, make_corridor_expert

CORRIDOR = "tests.success_envs:Corridor-v0"
ENDLESS = "tests.success_envs:EndlessCorridor-v0"
RESULTS = Path(__file__).parents[2] / "docs" / "results" / "results.json"


def _eval(env_kwargs, policy=None, episodes=3, **kwargs) -> EvalResult:
    return evaluate(policy or CorridorPolicy(), kwargs.pop("env", CORRIDOR), env_kwargs, episodes, num_envs=1,
                    fidelity=None, **kwargs)


@pytest.mark.parametrize(
    "signal, config, source",
    [
        ("is_success", SuccessConfig(), "info['is_success']"),
        ("success", SuccessConfig(), "info['success']"),
        ("method", SuccessConfig(), "env.is_success()['task']"),
        ("reached", SuccessConfig(key="reached"), "info['reached']"),
        ("none", SuccessConfig(reward_threshold=0.5), "reward >= 0.5"),
    ],
)
def test_each_convention_judges_a_goal_reaching_episode(signal, config, source):
    result = _eval({"signal": signal, "terminate_on_success": False}, success=config)
    assert result.success_source == source and result.successes == 3 and result.success_rate == 1.0
    assert result.failures == {} and all(r.success_step == GOAL and r.steps == LIMIT for r in result.records)
    assert (result.success_key, result.success_reward_threshold) == (config.key, config.reward_threshold)
    assert f"by {source}" in result.summary().splitlines()[0]


def test_final_step_conventions_need_success_at_the_end_any_step_ones_do_not():
    passing = CorridorPolicy(target=10)  # walks through the goal and on
    final = _eval({"signal": "is_success", "terminate_on_success": False}, passing)
    anytime = _eval({"signal": "success", "terminate_on_success": False}, passing)
    assert final.successes == 0 and final.failures == {"timeout": 3}
    assert anytime.successes == 3 and [r.success_step for r in anytime.records] == [GOAL] * 3


@pytest.mark.parametrize("num_envs", [1, 2])
def test_an_episode_that_terminates_with_success_is_never_a_failure(num_envs):
    # The env's reset info says success False: the verdict must come from the final step's info, before reset.
    result = evaluate(CorridorPolicy(), CORRIDOR, {"signal": "success"}, 4, num_envs=num_envs, fidelity=None)
    assert result.successes == 4 and result.failures == {}
    assert all(r.success and r.failure is None and r.steps == GOAL for r in result.records)


def test_failures_are_named_in_the_envs_terms_never_just_terminated():
    falls = CorridorPolicy(target=-1)
    assert _eval({}, falls).failures == {"terminated_without_success": 3}
    assert _eval({"name_failure": True}, falls).failures == {"fell": 3}
    assert _eval({}, CorridorPolicy(target=0)).failures == {"timeout": 3}


def test_no_success_signal_reports_returns_and_lengths_instead_of_a_rate(tmp_path):
    result = _eval({"signal": "none"}, episodes=2)
    assert result.success_source is None and result.success_rate is None and result.successes is None
    assert result.success_ci95 is None and result.failures == {}
    assert result.return_mean == 1.0 and result.return_std == 0.0 and result.length_mean == GOAL
    first, second = result.summary().splitlines()[:2]
    assert "no success signal" in first and "--success-key" in first
    assert second.startswith("return 1") and "episode length 3.0" in second
    result.to_json(tmp_path / "eval.json")
    assert EvalResult.from_json(tmp_path / "eval.json") == result


def test_a_named_key_the_env_never_reports_is_an_error_naming_its_keys():
    with pytest.raises(ValueError, match=r"never reported info\['goal'\].*'is_success'"):
        _eval({}, success=SuccessConfig(key="goal"))


class _LateIsSuccess(gymnasium.Env):
    """Reports info["success"] at every step, and info["is_success"] (disagreeing) only at the last, the third."""

    observation_space, action_space = spaces.Box(0.0, 1.0, (1,), np.float32), spaces.Discrete(1)

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        info = {"success": 1.0} | ({"is_success": False} if self.t == 3 else {})
        return np.zeros(1, np.float32), 0.0, self.t == 3, False, info


def test_the_first_convention_reported_in_the_episode_decides():
    env = JudgeSuccess(_LateIsSuccess())
    env.reset()
    verdicts = [judgement_in(env.step(0)[-1]) for _ in range(3)]
    assert verdicts[1] == Judgement(True, 1, "info['success']")
    assert verdicts[2] == Judgement(False, None, "info['is_success']")


def test_success_values_may_be_booleans_or_numbers():
    assert as_success(True, "x") is True and as_success(np.float32(1.0), "x") is True
    assert as_success(0, "x") is False and as_success(np.array([0.0]), "x") is False
    assert as_success(None, "x") is None
    for bad in ("yes", float("nan"), [1, 0]):
        with pytest.raises(ValueError, match="info"):
            as_success(bad, "info['success']")


def test_success_config_rejects_ambiguous_or_empty_signals():
    with pytest.raises(ValueError, match="not both"):
        SuccessConfig(key="reached", reward_threshold=1.0)
    with pytest.raises(ValueError, match="non-empty"):
        SuccessConfig(key="")
    with pytest.raises(ValueError, match="finite"):
        SuccessConfig(reward_threshold=float("inf"))


def test_max_steps_bounds_an_env_without_a_time_limit_and_overrides_one():
    with pytest.raises(ValueError, match="no registered time limit.*--max-steps"):
        _eval({}, env=ENDLESS)
    bounded = _eval({}, CorridorPolicy(target=0), env=ENDLESS, max_steps=5)
    assert bounded.max_steps == 5 and bounded.failures == {"timeout": 3}
    assert all(r.steps == 5 for r in bounded.records)
    shorter = _eval({}, max_steps=GOAL - 1)  # the goal is now out of reach
    assert shorter.successes == 0 and all(r.steps == GOAL - 1 for r in shorter.records)


def test_completion_time_in_seconds_with_dt_else_in_steps():
    timed = _eval({"dt": 0.5})
    assert timed.dt == 0.5 and timed.completion_time_mean_s == pytest.approx(GOAL * 0.5)
    assert timed.records[0].duration_s == pytest.approx(GOAL * 0.5) and " s (successful" in timed.summary()
    untimed = _eval({})
    assert untimed.dt is None and untimed.completion_time_mean_s is None and untimed.records[0].duration_s is None
    assert untimed.completion_steps_mean == GOAL and "3.0 ± 0.0 steps (successful episodes" in untimed.summary()


def test_collect_stores_the_same_judgement(tmp_path):
    summary = collect(CORRIDOR, 2, out=tmp_path / "c.hdf5", env_kwargs={"signal": "success"},
                      expert_fn=make_corridor_expert, progress=False)
    assert summary.successes == 2
    _, info = load_demonstrations(tmp_path / "c.hdf5")
    assert all(e.success for e in info.episodes)
    with pytest.raises(ValueError, match="no success signal"):
        collect(CORRIDOR, 1, out=tmp_path / "n.hdf5", env_kwargs={"signal": "none"}, require_success=True,
                expert_fn=make_corridor_expert, progress=False)


def test_committed_results_still_load():
    cell = json.loads(RESULTS.read_text())["cells"][0]["result"]  # beside the result: training time etc.
    added = ("max_steps", "success_key", "success_reward_threshold", "success_source", "return_mean", "return_std",
             "length_mean", "length_std", "dt", "completion_steps_mean", "completion_steps_std", "diagnostics")
    cell = {k: v for k, v in cell.items() if k not in added}  # as written before those fields existed
    result = EvalResult.from_dict(cell)
    assert result.success_source == "info['is_success']" and result.successes == cell["successes"]
    assert result.return_mean is None and result.summary().startswith(f"{cell['env_name']}: success")

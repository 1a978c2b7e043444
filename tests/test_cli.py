"""The `stochact` command end to end with tiny budgets, and its one-line errors."""

from __future__ import annotations

import dataclasses
import json

import h5py
import pytest
from typer.testing import CliRunner

import stochact
from stochact.cli import app
from stochact.data.collect import collect
from tests.gridworld import make_grid_expert

pytestmark = pytest.mark.robotics

runner = CliRunner()


def _run(*args: str):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def test_collect_train_eval_analyze(tmp_path):
    data = tmp_path / "car.hdf5"
    run = tmp_path / "run"
    result = _run("collect", "stochact/DriveStraight-v0", "--episodes", 3, "--seed", 7, "--out", data, "--no-progress")
    assert result.exit_code == 0, result.output
    assert "wrote 3 episodes" in result.stdout
    with h5py.File(data) as file:
        assert sorted(file["data"]) == ["demo_0", "demo_1", "demo_2"]
        assert file["data/demo_0"].attrs["seed"] == 7

    result = _run("train", data, "--policy.method", "independent", "--training.steps", 30, "--out", run, "--no-progress")
    assert result.exit_code == 0, result.output
    assert {"policy.json", "model.safetensors", "metrics.jsonl", "run.json"} <= {p.name for p in run.iterdir()}
    saved = json.loads((run / "run.json").read_text())
    assert saved["task"]["env_args"]["env_name"] == "stochact/DriveStraight-v0"
    assert saved["run"]["policy"]["method"] == "independent" and saved["run"]["training"]["steps"] == 30
    assert saved["run"]["training"]["batch_size"] == 64 and saved["run"]["data"]["streaming"] is False  # settled
    assert [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()][-1] == 29

    result = _run("eval", run, "--episodes", 2, "--seed", 3, "--num-envs", 1, "--no-progress")
    assert result.exit_code == 0, result.output
    report = json.loads((run / "eval.json").read_text())
    assert report["episodes"] == 2 and [r["seed"] for r in report["records"]] == [3, 4]
    assert 0 <= report["success_ci95"][0] <= report["success_rate"] <= report["success_ci95"][1] <= 1
    assert report["fidelity"]["metric"] == "energy_distance"
    assert "stochact/DriveStraight-v0: success" in result.stdout

    result = _run("analyze", data, "--out", tmp_path / "analysis")
    assert result.exit_code == 0, result.output
    assert "stochastic given the observation:" in result.stdout and "independence:" in result.stdout
    assert (tmp_path / "analysis" / "marginal_0.png").is_file()
    assert (tmp_path / "analysis" / "stochasticity.json").is_file()


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory):
    """A dataset and a checkpoint of the gridworld (fast to train)."""
    root = tmp_path_factory.mktemp("grid")
    collect("tests.gridworld:GridWorld-v0", 4, out=root / "grid.hdf5", expert_fn=make_grid_expert, progress=False)
    result = _run("train", root / "grid.hdf5", "--policy.method", "autoregressive", "--training.steps", 5, "--out", root / "run",
                  "--no-progress")
    assert result.exit_code == 0, result.output
    return root


def _assert_one_line_error(result, *fragments: str):
    assert result.exit_code != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_unknown_task_and_method(tmp_path, grid_run):
    _assert_one_line_error(_run("collect", "stochact/Nope-v0", "-n", 1, "--out", tmp_path / "x.hdf5"), "unknown task")
    _assert_one_line_error(
        _run("collect", "stochact/DriveStraight-v0", "-n", 1, "--env-kwargs", '{"bogus": 1}', "--out", tmp_path / "x.hdf5"),
        "bad env_kwargs", "bogus",
    )
    _assert_one_line_error(
        _run("collect", "stochact/DriveStraight-v0", "-n", 1, "--env-kwargs", "[1]", "--out", tmp_path / "x.hdf5"),
        "--env-kwargs must be a JSON object",
    )
    _assert_one_line_error(
        _run("collect", "stochact/DriveStraight-v0", "-n", 1, "--expert-options", '{"NOPE": 1}', "--out", tmp_path / "x.hdf5"),
        "DriveStraightExpert has no setting 'NOPE'",
    )
    _assert_one_line_error(
        _run("train", grid_run / "grid.hdf5", "--policy.method", "telepathy", "--out", tmp_path / "r"),
        "unknown method 'telepathy'", "autoregressive",
    )


def test_missing_and_corrupt_datasets(tmp_path):
    _assert_one_line_error(
        _run("train", tmp_path / "missing.hdf5", "--policy.method", "independent", "--out", tmp_path / "r"), "does not exist"
    )
    corrupt = tmp_path / "corrupt.hdf5"
    corrupt.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    _assert_one_line_error(_run("train", corrupt, "--policy.method", "independent", "--out", tmp_path / "r"), "corrupt.hdf5")
    _assert_one_line_error(_run("analyze", corrupt), "not a readable HDF5 file")


def test_unwritable_outputs(tmp_path, grid_run):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    _assert_one_line_error(_run("train", grid_run / "grid.hdf5", "--policy.method", "independent", "--out", blocker / "run"),
                           "cannot write to output folder")
    _assert_one_line_error(_run("collect", "stochact/DriveStraight-v0", "-n", 1, "--out", blocker / "d.hdf5"),
                           "cannot write")
    _assert_one_line_error(_run("analyze", grid_run / "grid.hdf5", "--out", blocker / "analysis"), "cannot write")


def test_checkpoint_that_does_not_fit_the_task(tmp_path, grid_run):
    run = grid_run / "run"
    run_path = run / "run.json"
    original = run_path.read_text()
    try:
        saved = json.loads(original)
        saved["task"]["env_args"]["env_name"] = "stochact/DriveStraight-v0"  # 8 sensor bits, not a grid position
        run_path.write_text(json.dumps(saved))
        _assert_one_line_error(_run("eval", run, "-n", 1, "--num-envs", 1), "does not match")
    finally:
        run_path.write_text(original)
    _assert_one_line_error(_run("eval", tmp_path, "-n", 1), "run.json is missing")
    (tmp_path / "run.json").write_text("{}")
    _assert_one_line_error(_run("eval", tmp_path, "-n", 1), "run.json is not a stochact-run/1 file")
    (tmp_path / "run.json").write_text('{"format": "stochact-run/1", "task": []}')
    _assert_one_line_error(_run("eval", tmp_path, "-n", 1), "run.json is damaged")


def test_a_saved_run_config_repeats_the_run_and_options_after_it_change_only_what_they_name(tmp_path, grid_run):
    first, second = tmp_path / "first", tmp_path / "second"
    args = ("--policy.method", "independent", "--policy.head.hidden_sizes", 16, 16, "--training.steps", 6, "--no-progress")
    assert _run("train", grid_run / "grid.hdf5", "--out", first, *args).exit_code == 0
    result = _run("train", "--config", first / "run.json", "--out", second, "--training.seed", 1, "--no-progress")
    assert result.exit_code == 0, result.output
    before, after = (json.loads((run / "run.json").read_text())["run"] for run in (first, second))
    assert after["policy"] == before["policy"] and after["policy"]["head"]["hidden_sizes"] == [16, 16]
    assert {k: v for k, v in after["training"].items() if before["training"][k] != v} == {"seed": 1}
    assert after["data"] == before["data"] and after["out"] == str(second)
    repeated = tmp_path / "repeated"
    assert _run("train", "--config", first / "run.json", "--out", repeated, "--no-progress").exit_code == 0
    assert (repeated / "model.safetensors").read_bytes() == (first / "model.safetensors").read_bytes()


def test_eval_records_the_success_signal_and_time_limit(grid_run):
    run = grid_run / "run"
    args = ("eval", run, "-n", 2, "--num-envs", 1, "--no-fidelity", "--no-progress")
    result = _run(*args, "--success-key", "is_success", "--max-steps", 4)
    assert result.exit_code == 0, result.output
    report = json.loads((run / "eval.json").read_text())
    assert (report["success_key"], report["success_source"], report["max_steps"]) == ("is_success", "info['is_success']", 4)
    assert all(r["steps"] <= 4 for r in report["records"])  # the grid's goal is 6 steps away: none succeeds
    assert report["successes"] == 0 and sum(report["failures"].values()) == 2
    _assert_one_line_error(_run(*args, "--success-key", "goal"), "never reported info['goal']")
    _assert_one_line_error(_run(*args, "--success-key", "is_success", "--success-reward", 1), "not both")


def test_a_batch_larger_than_the_dataset_is_refused_with_its_size(tmp_path, grid_run):
    samples = json.loads((grid_run / "run" / "run.json").read_text())["task"]["samples"]
    _assert_one_line_error(
        _run("train", grid_run / "grid.hdf5", "--policy.method", "independent", "--training.batch_size", 20_000_000, "--out", tmp_path / "r"),
        "training.batch_size 20000000 is larger than", f"{samples} samples; pass at most 64",
    )
    assert not any((tmp_path / "r").iterdir())


def test_a_missing_optional_dependency_names_its_extra(tmp_path, grid_run, monkeypatch):
    import importlib.util
    import sys

    monkeypatch.setitem(sys.modules, "pyarrow", None)  # `import pyarrow` now fails as if it were not installed
    _assert_one_line_error(
        _run("export", grid_run / "grid.hdf5", "--fps", 10, "--out", tmp_path / "lerobot"),
        'stochact export needs the formats extra (module pyarrow is missing): pip install "stochact[formats]"',
    )
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "tensorboard" else find_spec(name, *a))
    _assert_one_line_error(
        _run("train", grid_run / "grid.hdf5", "--policy.method", "independent", "--training.tensorboard", tmp_path / "tb", "--out", tmp_path / "r"),
        "stochact train needs the formats extra (module tensorboard is missing)",
    )


def test_an_unknown_expert_option_stops_eval_before_any_rollout(tmp_path, monkeypatch):
    import stochact.evaluation.evaluate

    data, run = tmp_path / "car.hdf5", tmp_path / "run"
    assert _run("collect", "stochact/DriveStraight-v0", "-n", 1, "--out", data, "--no-progress").exit_code == 0
    assert _run("train", data, "--policy.method", "independent", "--training.steps", 2, "--out", run, "--no-progress").exit_code == 0

    def no_rollouts(*args, **kwargs):
        raise AssertionError("rolled out before checking the demonstrator's options")

    monkeypatch.setattr(stochact.evaluation.evaluate, "_run_share", no_rollouts)
    _assert_one_line_error(
        _run("eval", run, "-n", 1, "--num-envs", 1, "--expert-options", '{"NOPE": 1}'),
        "DriveStraightExpert has no setting 'NOPE'",
    )


def test_non_finite_float_options_are_refused(tmp_path, grid_run):
    for option, value, message in (("--training.lr", "inf", "training.lr must be a finite number > 0, got inf"),
                                   ("--training.ema_decay", "nan", "training.ema_decay must be in (0, 1), got nan")):
        result = _run("train", grid_run / "grid.hdf5", "--policy.method", "independent", option, value, "--out", tmp_path / "r")
        shown = " ".join(result.stderr.replace("│", " ").split())  # the usage error's box, unwrapped
        assert result.exit_code == 2 and message in shown and "Traceback" not in result.output
        assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("method", stochact.methods())
def test_every_option_of_the_run_config_is_a_dotted_name_in_train_help(method, monkeypatch, capsys):
    import re

    from stochact.config import DataConfig, parse_train_command
    from stochact.model.config import PolicyConfig
    from stochact.training.config import TrainingConfig

    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        parse_train_command(["--policy.method", method, "--help"])
    shown = set(re.findall(r"--[a-z_.]+", capsys.readouterr().out))
    parts = {f"policy.{part}": config for part, config in PolicyConfig.parts(method).items()}
    parts.update({"training": TrainingConfig, "data": DataConfig})
    expected = {f"--{prefix}.{field.name}" for prefix, config in parts.items() for field in dataclasses.fields(config)}
    assert expected <= shown, sorted(expected - shown)


def test_train_and_eval_run_a_policy_that_reads_its_previous_actions(tmp_path, grid_run):
    run = tmp_path / "run"
    result = _run("train", grid_run / "grid.hdf5", "--policy.method", "independent", "--policy.encoder.previous_actions",
                  2, "--training.steps", 5, "--out", run, "--no-progress")
    assert result.exit_code == 0, result.output
    assert json.loads((run / "run.json").read_text())["run"]["policy"]["encoder"]["previous_actions"] == 2
    assert stochact.load_policy(run).config.encoder.previous_actions == 2
    result = _run("eval", run, "--episodes", 2, "--num-envs", 1, "--no-progress", "--no-fidelity")
    assert result.exit_code == 0, result.output
    assert json.loads((run / "eval.json").read_text())["episodes"] == 2

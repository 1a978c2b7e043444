"""Nothing a command writes is lost or redirected: a link planted where an output goes is replaced, never written
through (the file it points to keeps its content), and a folder that holds anything but a finished stochact run is
not trained into without --overwrite."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from stochact.cli import app

runner = CliRunner()
TASK = "stochact/DriveStraight-v0"
VICTIM = "the user's own data\n"


def _run(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def _ok(*args):
    result = _run(*args)
    assert result.exit_code == 0, result.output
    return result


def _one_line_error(result, fragment: str) -> None:
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert fragment in lines[0], lines[0]


def _plant(path, victims):
    """Replace `path` with a link to a fresh victim file (in a folder of its own); returns the victim."""
    victims.mkdir(exist_ok=True)
    victim = victims / f"{path.parent.name}-{path.name}"
    victim.write_text(VICTIM)
    if path.exists() or path.is_symlink():
        path.unlink()
    path.symlink_to(victim)
    return victim


def _assert_replaced(path, victim) -> None:
    assert victim.read_bytes() == VICTIM.encode(), f"{path} was written through its link to {victim}"
    assert path.is_file() and not path.is_symlink(), path


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A dataset and a finished run on it."""
    root = tmp_path_factory.mktemp("outputs")
    _ok("collect", TASK, "-n", 2, "--out", root / "car.hdf5", "--no-progress")
    _ok("train", root / "car.hdf5", "--policy.method", "independent", "--training.steps", 4, "--training.checkpoint_every", 2, "--out", root / "run",
        "--no-progress")
    return root


def test_train_replaces_planted_links(finished, tmp_path):
    run = finished / "run"
    names = ["metrics.jsonl", "run.json", "policy.json", "model.safetensors", "last/policy.json", "last/training.json"]
    victims = {name: _plant(run / name, tmp_path / "victims") for name in names}
    _ok("train", finished / "car.hdf5", "--policy.method", "independent", "--training.steps", 4, "--training.checkpoint_every", 2, "--out", run,
        "--no-progress")
    for name, victim in victims.items():
        _assert_replaced(run / name, victim)
    assert json.loads((run / "last" / "training.json").read_text())["step"] == 4


def test_eval_and_analyze_replace_planted_links(finished, tmp_path):
    run = finished / "run"
    victim = _plant(run / "eval.json", tmp_path / "victims")
    _ok("eval", run, "-n", 1, "--num-envs", 1, "--no-fidelity", "--no-diagnose", "--no-progress")
    _assert_replaced(run / "eval.json", victim)
    assert json.loads((run / "eval.json").read_text())["episodes"] == 1

    analysis = tmp_path / "analysis"
    _ok("analyze", finished / "car.hdf5", "--out", analysis)
    names = ["stochasticity.json", "report.html", "marginal_0.png"]
    victims = {name: _plant(analysis / name, tmp_path / "victims") for name in names}
    _ok("analyze", finished / "car.hdf5", "--out", analysis)
    for name, victim in victims.items():
        _assert_replaced(analysis / name, victim)


def test_collect_replaces_a_planted_link(tmp_path):
    out = tmp_path / "data.hdf5"
    victim = _plant(out, tmp_path / "victims")
    _ok("collect", TASK, "-n", 1, "--out", out, "--no-progress")
    _assert_replaced(out, victim)


def test_a_dataset_being_replaced_stays_whole_until_the_new_one_closes(tmp_path):
    from stochact.data.hdf5 import DemoWriter, load_demonstrations

    out = tmp_path / "data.hdf5"
    _ok("collect", TASK, "-n", 2, "--out", out, "--no-progress")
    before = out.read_bytes()
    _, info = load_demonstrations(out, use_env=False)
    with DemoWriter(out, TASK, {}, observation_space=info.observation_space, action_space=info.action_space):
        assert out.read_bytes() == before  # a kill now would leave the old dataset as it was
    with pytest.raises(ValueError, match="no complete demos"):  # the new, empty dataset is now in place
        load_demonstrations(out, use_env=False)
    assert [p.name for p in tmp_path.iterdir()] == ["data.hdf5"]  # no temporary file left behind


def test_appending_through_a_link_is_refused(tmp_path):
    from stochact.data.hdf5 import DemoWriter

    out = tmp_path / "data.hdf5"
    victim = _plant(out, tmp_path / "victims")
    with pytest.raises(ValueError, match="symbolic link"):
        DemoWriter(out, TASK, {}, append=True)
    assert victim.read_text() == VICTIM


def test_export_refuses_a_used_folder(finished, tmp_path):
    out = tmp_path / "export"
    out.mkdir()
    (out / "notes.txt").write_text(VICTIM)
    _one_line_error(_run("export", finished / "car.hdf5", "--out", out, "--fps", 10), "not empty")
    assert [p.name for p in out.iterdir()] == ["notes.txt"] and (out / "notes.txt").read_text() == VICTIM


def test_train_refuses_a_folder_that_is_not_a_run(finished, tmp_path):
    data = finished / "car.hdf5"
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.jpg").write_text(VICTIM)
    (out / "last").mkdir()
    (out / "last" / "keep.txt").write_text(VICTIM)
    args = ("train", data, "--policy.method", "independent", "--training.steps", 2, "--out", out, "--no-progress")
    _one_line_error(_run(*args), "unfinished run")
    (out / "last" / "keep.txt").unlink()
    (out / "last").rmdir()
    _one_line_error(_run(*args), "--overwrite")
    assert sorted(p.name for p in out.iterdir()) == ["holiday.jpg"] and (out / "holiday.jpg").read_text() == VICTIM
    _ok(*args, "--overwrite")
    assert (out / "holiday.jpg").read_text() == VICTIM and (out / "policy.json").is_file()


def test_a_failed_rerun_keeps_the_finished_runs_checkpoint(finished, tmp_path):
    run = finished / "run"
    before = (run / "last" / "model.safetensors").read_bytes()
    # lr 1e30 blows the weights up at the first step: the run stops before its first checkpoint (step 50).
    result = _run("train", finished / "car.hdf5", "--policy.method", "independent", "--training.steps", 100, "--training.checkpoint_every", 50,
                  "--training.lr", 1e30, "--out", run, "--no-progress")
    _one_line_error(result, "training diverged at step")
    assert "last good checkpoint (step 4)" in result.stderr
    assert (run / "last" / "model.safetensors").read_bytes() == before

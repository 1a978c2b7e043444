"""End to end on a tiny configuration: collect -> train -> evaluate -> report, then resume."""

import dataclasses
import json

import pytest
from typer.testing import CliRunner

from stochact.training import checkpoint
from stochact.cli import app
from stochact.experiments.reproduce import ReproduceConfig, cell_dir, check_supported, finished, load_cell, plan, run, trained_steps

TINY = dict(tasks=("DriveStraight",), methods=("independent", "autoregressive"), seeds=1, episodes=2, steps=20, workers=1)


def test_reproduce_writes_the_report_and_resumes(tmp_path):
    logs: list[str] = []
    results = run(ReproduceConfig(**TINY, out=tmp_path), log=logs.append)
    report = (tmp_path / "report.md").read_text()
    assert "Table I: driving the RC car straight" in report
    assert "| autoregressive | 90.0% |" in report  # the paper's figure beside ours
    saved = json.loads((tmp_path / "results.json").read_text())
    assert {c["cell"]["method"] for c in saved["cells"]} == {"independent", "autoregressive"}
    assert saved["table"]["DriveStraight"]["independent"]["episodes"] == 2
    assert (tmp_path / "success.png").stat().st_size > 0
    assert (tmp_path / "paths_DriveStraight.png").stat().st_size > 0
    assert list((tmp_path / "analysis" / "DriveStraight").glob("*.png"))
    assert results["analysis"]["DriveStraight"]["verdict"]

    cell = plan(ReproduceConfig(**TINY, out=tmp_path))[0]
    stamp = (cell_dir(tmp_path, cell) / "eval.json").stat().st_mtime_ns
    logs.clear()
    run(ReproduceConfig(**TINY, out=tmp_path), log=logs.append)
    assert "2 already finished" in logs[0] and "0 to run" in logs[0]
    assert (cell_dir(tmp_path, cell) / "eval.json").stat().st_mtime_ns == stamp

    logs.clear()
    run(ReproduceConfig(**{**TINY, "steps": 21}, out=tmp_path), log=logs.append)
    assert "0 already finished" in logs[0]  # a different configuration is recomputed, not reused


def test_quick_mode_shrinks_the_budget():
    config = ReproduceConfig(quick=True)
    assert (config.seeds, config.episodes, config.steps, config.fidelity) == (1, 20, 1000, False)
    assert config.tasks == ("DriveStraight", "LineFollow", "Reach", "PushPen", "PickPlace")


def test_the_arm_runs_from_pixels_of_the_chosen_size_and_the_car_is_untouched():
    cells = plan(ReproduceConfig(tasks=("Reach", "DriveStraight"), methods=("independent",), seeds=1, arm_obs="image", arm_image_size=96))
    by_task = {c.task: c.env_kwargs for c in cells}
    assert by_task["Reach"] == {"obs_mode": "image", "image_size": 96}
    assert "obs_mode" not in by_task["DriveStraight"]
    assert plan(ReproduceConfig(tasks=("Reach",), methods=("independent",), seeds=1))[0].env_kwargs == {"obs_mode": "state"}


def test_from_pixels_each_arm_task_takes_its_own_image_size_and_augmentation_unless_one_size_is_set():
    tasks, methods = ("Reach", "PickPlace", "DriveStraight"), ("autoregressive",)
    own = {c.task: c for c in plan(ReproduceConfig(tasks=tasks, methods=methods, seeds=1, arm_obs="image"))}
    assert (own["Reach"].env_kwargs["image_size"], own["PickPlace"].env_kwargs["image_size"]) == (64, 150)
    # Every arm task shifts by the same share of its image side: 3 px at 64, 8 px at 150.
    assert own["Reach"].policy_kwargs["random_shift"] == 3 and own["PickPlace"].policy_kwargs["random_shift"] == 8
    assert "random_shift" not in own["DriveStraight"].policy_kwargs
    set_size = {c.task: c for c in plan(ReproduceConfig(tasks=tasks, methods=methods, seeds=1, arm_obs="image", arm_image_size=64))}
    assert set_size["PickPlace"].env_kwargs["image_size"] == 64
    assert set_size["PickPlace"].policy_kwargs["random_shift"] == 3  # the same share of the image side
    state = plan(ReproduceConfig(tasks=("PickPlace",), methods=methods, seeds=1))[0]
    assert "random_shift" not in state.policy_kwargs and state.env_kwargs == {"obs_mode": "state"}


def test_the_joint_head_bins_the_cars_pwm_and_unsupported_cells_are_refused_before_any_runs():
    cells = plan(ReproduceConfig(tasks=("DriveStraight", "Reach"), methods=("joint", "independent"), seeds=1))
    kwargs = {(c.task, c.method): c.policy_kwargs for c in cells}
    assert kwargs[("DriveStraight", "joint")]["continuous"] == "bins"
    assert kwargs[("DriveStraight", "independent")]["continuous"] == "values"  # the paper's GMM-4 stays
    check_supported(cells)

    unsupported = dataclasses.replace(cells[0], policy_kwargs={**cells[0].policy_kwargs, "continuous": "values"})
    with pytest.raises(ValueError, match=r"^DriveStraight/joint: the joint head needs an all-categorical action space"):
        check_supported([unsupported])


def test_bad_input_is_one_line_and_non_zero(tmp_path):
    runner = CliRunner()
    for args, message in [
        (["--tasks", "Juggle"], "unknown task(s) ['Juggle']"),
        (["--methods", "pixelcnn"], "unknown method(s) ['pixelcnn']"),
        (["--arm-obs", "image", "--arm-image-size", "8"], "arm_image_size must be in [16, 640] pixels, got 8"),
    ]:
        result = runner.invoke(app, ["reproduce", *args, "--out", str(tmp_path / "r")])
        assert result.exit_code == 1
        assert message in result.output and "Traceback" not in result.output
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = runner.invoke(app, ["reproduce", "--quick", "--out", str(blocker / "sub")])
    assert result.exit_code == 1 and "cannot write to output folder" in result.output


def test_a_cell_interrupted_mid_training_resumes_from_its_checkpoint(tmp_path, monkeypatch):
    config = dict(TINY, methods=("autoregressive",), checkpoint_every=5)
    save = checkpoint.save

    def save_then_die(run_dir, *args):
        save(run_dir, *args)
        if checkpoint.saved_step(run_dir) == 10:
            raise KeyboardInterrupt  # stands in for a kill right after the step-10 checkpoint

    monkeypatch.setattr(checkpoint, "save", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        run(ReproduceConfig(**config, out=tmp_path / "a"), log=lambda _: None)
    monkeypatch.setattr(checkpoint, "save", save)
    cell = plan(ReproduceConfig(**config, out=tmp_path / "a"))[0]
    assert not finished(tmp_path / "a", cell) and trained_steps(tmp_path / "a", cell) == 10

    logs: list[str] = []
    run(ReproduceConfig(**config, out=tmp_path / "a"), log=logs.append)
    assert any("resuming from its training checkpoint at step 10 of 20" in line for line in logs)
    run(ReproduceConfig(**config, out=tmp_path / "b"), log=lambda _: None)
    resumed, reference = (cell_dir(tmp_path / run_name, cell) / "policy" / "model.safetensors" for run_name in "ab")
    assert resumed.read_bytes() == reference.read_bytes()
    assert load_cell(tmp_path / "a", cell)["success_rate"] == load_cell(tmp_path / "b", cell)["success_rate"]


def test_a_cell_with_action_chunks_trains_on_its_episodes_chunks(tmp_path):
    import dataclasses

    from stochact import load_policy
    from stochact.experiments.reproduce import ensure_dataset, run_cell

    cell = plan(ReproduceConfig(**TINY, out=tmp_path))[1]
    cell = dataclasses.replace(cell, policy_kwargs={**cell.policy_kwargs, "chunk_size": 3}, fidelity=False)
    record = run_cell(tmp_path, cell, ensure_dataset(tmp_path, cell))
    assert record["episodes"] == 2
    assert load_policy(cell_dir(tmp_path, cell) / "policy").chunk_size == 3


def test_a_cells_run_json_repeats_the_cell_with_stochact_train(tmp_path):
    from stochact.experiments.reproduce import ensure_dataset, run_cell

    cell = dataclasses.replace(plan(ReproduceConfig(**TINY, out=tmp_path))[1], fidelity=False)
    run_cell(tmp_path, cell, ensure_dataset(tmp_path, cell))
    saved = cell_dir(tmp_path, cell) / "run.json"
    assert json.loads(saved.read_text())["run"]["policy"]["method"] == cell.method
    result = CliRunner().invoke(app, ["train", "--config", str(saved), "--out", str(tmp_path / "again"), "--no-progress"])
    assert result.exit_code == 0, result.output
    repeated, original = tmp_path / "again" / "model.safetensors", cell_dir(tmp_path, cell) / "policy" / "model.safetensors"
    assert repeated.read_bytes() == original.read_bytes()


def test_the_report_states_each_tasks_image_size_and_shift():
    from stochact.experiments.report import _image_size

    def results(arm_obs, *cells):
        entries = [{"cell": {"task": t, "env_kwargs": {"obs_mode": arm_obs, "image_size": s}, "policy_kwargs": k}} for t, s, k in cells]
        return {"config": {"arm_obs": arm_obs}, "cells": entries}

    mixed = results("image", ("Reach", 64, {}), ("PickPlace", 150, {"random_shift": 8}))
    assert _image_size(mixed) == " (Reach 64x64 px, PickPlace 150x150 px; random shift PickPlace 8 px)"
    assert _image_size(results("image", ("Reach", 64, {}), ("PushPen", 64, {}))) == " (64x64 px)"
    assert _image_size(results("state", ("Reach", 64, {}))) == ""

"""The command on other tools' datasets: export to LeRobot, analyze/train/eval from it, the report page,
TensorBoard logs, MP4 rollouts, and a dataset that names no env."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
from typer.testing import CliRunner

from stochact.cli import app
from stochact.data.collect import collect
from stochact.data.formats import load_dataset
from stochact.data.hdf5 import load_demonstrations
from stochact.data.lerobot import export_lerobot
from stochact.data.video import decode_mp4
from tests.gridworld import make_grid_expert

runner = CliRunner()
GRID = "tests.gridworld:GridWorld-v0"


def _run(*args):
    return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)


def test_export_then_analyze_train_and_eval_from_the_lerobot_folder(tmp_path):
    collect(GRID, 40, out=tmp_path / "grid.hdf5", expert_fn=make_grid_expert, progress=False)
    result = _run("export", tmp_path / "grid.hdf5", "--format", "lerobot", "--fps", 4, "--out", tmp_path / "lerobot")
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "lerobot/meta/info.json").read_text())["total_episodes"] == 40

    result = _run("analyze", tmp_path / "lerobot", "--out", tmp_path / "analysis")
    assert result.exit_code == 0, result.output
    page = (tmp_path / "analysis/report.html").read_text()
    verdict = page.index('class="verdict"')
    assert verdict < page.index("<img") and "joint model" in page[verdict:page.index("</p>", verdict)]
    assert page.count("data:image/png;base64,") == 3  # the heat map and two histograms, inlined

    run = tmp_path / "run"
    result = _run("train", tmp_path / "lerobot", "--policy.method", "autoregressive", "--training.steps", 20, "--out", run,
                  "--training.tensorboard", tmp_path / "tb", "--no-progress")
    assert result.exit_code == 0, result.output
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tmp_path / "tb")).Reload()
    losses = events.Scalars("train/loss")
    assert [event.step for event in losses] == [0, 19]
    assert losses[-1].value == json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])["loss"]

    result = _run("eval", run, "--episodes", 2, "--num-envs", 1, "--no-fidelity", "--video", tmp_path / "roll.mp4",
                  "--no-progress")
    assert result.exit_code == 0, result.output
    frames, times = decode_mp4(tmp_path / "roll.mp4")
    assert len(frames) >= 4 and np.all(np.diff(times) > 0)  # two rollouts of at least one step each


def test_export_chooses_which_keys_lerobot_sees_as_robot_and_environment_state(tmp_path):
    collect(GRID, 2, out=tmp_path / "grid.hdf5", expert_fn=make_grid_expert, progress=False)
    both = ("--environment-keys", "observation", "--state-keys", "observation")
    assert _run("export", tmp_path / "grid.hdf5", "--fps", 4, "--out", tmp_path / "both", *both).exit_code == 0
    info = json.loads((tmp_path / "both/meta/info.json").read_text())
    assert info["stochact"]["state_layout"] == {"observation.state": [["observation", 2]],
                                                "observation.environment_state": [["observation", 2]]}
    demos, _ = load_demonstrations(tmp_path / "grid.hdf5")
    back, _ = load_dataset(tmp_path / "both")
    np.testing.assert_array_equal(back.observations, demos.observations)

    result = _run("export", tmp_path / "grid.hdf5", "--fps", 4, "--out", tmp_path / "bad", "--state-keys", "wheels")
    assert result.exit_code == 1 and len(result.stderr.splitlines()) == 1
    assert "robot state keys ['wheels'] are not vector observations" in result.stderr and not (tmp_path / "bad").exists()


def test_a_dataset_without_env_trains_and_eval_asks_for_env(tmp_path):
    collect(GRID, 3, out=tmp_path / "grid.hdf5", expert_fn=make_grid_expert, progress=False)
    demos, info = load_demonstrations(tmp_path / "grid.hdf5")
    export_lerobot(demos, dataclasses.replace(info, env_name=None, env_kwargs={}, env_type=None), tmp_path / "anon", fps=4)
    run = tmp_path / "run"
    assert _run("train", tmp_path / "anon", "--policy.method", "independent", "--training.steps", 5, "--out", run, "--no-progress").exit_code == 0

    result = _run("eval", run, "--episodes", 1, "--no-progress")
    assert result.exit_code == 1
    assert result.stderr.startswith("error: ") and "pass --env" in result.stderr and len(result.stderr.splitlines()) == 1
    result = _run("eval", run, "--episodes", 1, "--num-envs", 1, "--env", GRID, "--no-fidelity", "--no-progress")
    assert result.exit_code == 0, result.output
    assert "wrote" in result.stdout

    result = _run("export", tmp_path / "grid.hdf5", "--format", "minari", "--out", tmp_path / "m")
    assert result.exit_code == 1 and "known formats: lerobot" in result.stderr
    result = _run("export", tmp_path / "anon", "--out", tmp_path / "again")
    assert result.exit_code == 0 and "at 4 fps" in result.stdout  # the source's own rate

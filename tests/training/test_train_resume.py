"""A training run killed with SIGKILL and resumed ends bit-identical to one that was never interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

import stochact
from stochact.training import checkpoint
from stochact.cli import app
from stochact.data.collect import collect
from tests.gridworld import make_grid_expert

ROOT = Path(__file__).resolve().parents[2]
STEPS, EVERY, KILL_AT = 200, 50, 130
TRAIN = ("--training.steps", STEPS, "--training.checkpoint_every", EVERY, "--training.val_fraction", 0.2, "--training.val_every", 40, "--no-progress")

# Runs `stochact ARGS` in a fresh process that SIGKILLs itself before its (KILL_AT + 1)-th training step: a
# deterministic stand-in for a kill from outside, between two checkpoints.
DOOMED_RUN = """
import os, signal, sys
import stochact.model.policy
from stochact.cli import app

kill_at, build_policy = int(sys.argv[1]), stochact.model.policy.build_policy

def build_doomed_policy(*args, **kwargs):
    policy = build_policy(*args, **kwargs)
    step, calls = policy.head.training_step, []
    def training_step(*a, **k):
        calls.append(1)
        if len(calls) > kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return step(*a, **k)
    policy.head.training_step = training_step
    return policy

stochact.model.policy.build_policy = build_doomed_policy  # what `stochact train` builds its policy with
app(sys.argv[2:], prog_name="stochact")
"""


def _train(*args) -> "object":
    return CliRunner().invoke(app, ["train", *map(str, args)], catch_exceptions=False)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("resume") / "grid.hdf5"
    collect("tests.gridworld:GridWorld-v0", 12, out=path, env_kwargs={"continuous": True}, expert_fn=make_grid_expert,
            progress=False)
    return path


# wgan shares gan's two optimisers and differs only in its critic's loss; its 5 critic steps would triple the time.
RESUMED_METHODS = [m for m in stochact.methods() if m != "wgan"]
# ...and once with a weight average, which the checkpoint carries beside the weights.
RESUMED_RUNS = [(method, ()) for method in RESUMED_METHODS] + [("variational", ("--training.ema_decay", 0.99))]


@pytest.mark.slow  # trains every method twice, in subprocesses killed and resumed
@pytest.mark.parametrize("method, options", RESUMED_RUNS, ids=lambda value: "-".join(map(str, value)) if isinstance(value, tuple) else value)
def test_killed_and_resumed_run_matches_an_uninterrupted_one(method, options, dataset, tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT)]),
           "OMP_NUM_THREADS": str(torch.get_num_threads())}
    killed = subprocess.run(
        [sys.executable, "-c", DOOMED_RUN, str(KILL_AT), "train", str(dataset), "--policy.method", method, "--out", str(tmp_path / "a"),
         *map(str, TRAIN + options)],
        env=env, cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert json.loads((tmp_path / "a" / "last" / checkpoint.PROGRESS_FILE).read_text())["step"] == KILL_AT // EVERY * EVERY

    result = _train(dataset, "--policy.method", method, "--out", tmp_path / "a", *TRAIN, *options, "--resume")
    assert result.exit_code == 0, result.output
    reference = _train(dataset, "--policy.method", method, "--out", tmp_path / "b", *TRAIN, *options)
    assert reference.exit_code == 0, reference.output

    for name in ("model.safetensors", "last/model.safetensors", "last/training.pt"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    resumed_log, reference_log = ((tmp_path / run / "metrics.jsonl").read_text().splitlines() for run in "ab")
    strip = lambda lines: [{k: v for k, v in json.loads(line).items() if k != "samples_per_s"} for line in lines]
    assert strip(resumed_log) == strip(reference_log)
    losses = {r["step"]: r["val_loss"] for r in map(json.loads, resumed_log) if "val_loss" in r}
    assert (tmp_path / "a" / "best").exists() == bool(losses)  # a GAN has no validation loss, so no best checkpoint
    if losses:
        assert (tmp_path / "a" / "best" / "best.json").read_text() == (tmp_path / "b" / "best" / "best.json").read_text()
        best = json.loads((tmp_path / "a" / "best" / "best.json").read_text())
        assert best["val_loss"] == min(losses.values()) == losses[best["step"]]


def _one_line_error(result) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


def test_resuming_what_cannot_be_resumed_is_a_one_line_error(dataset, tmp_path):
    run = tmp_path / "run"
    assert "nothing to resume" in _one_line_error(_train(dataset, "--policy.method", "independent", "--out", run, "--training.steps", 20, "--resume"))
    assert _train(dataset, "--policy.method", "independent", "--out", run, "--training.steps", 20, "--no-progress").exit_code == 0
    assert "already finished its 20 steps" in _one_line_error(
        _train(dataset, "--policy.method", "independent", "--out", run, "--training.steps", 20, "--resume")
    )
    message = _one_line_error(_train(dataset, "--policy.method", "independent", "--out", run, "--training.steps", 20, "--training.lr", 0.01, "--resume"))
    assert "different settings (lr: 0.001 -> 0.01)" in message
    message = _one_line_error(_train(dataset, "--policy.method", "independent", "--out", run, "--training.steps", 20, "--training.ema_decay", 0.9, "--resume"))
    assert "different settings (ema_decay:" in message


def test_a_fresh_run_keeps_the_earlier_checkpoint_until_its_own_first_one(dataset, tmp_path, monkeypatch):
    run = tmp_path / "run"
    assert _train(dataset, "--policy.method", "independent", "--out", run, "--training.steps", 20, "--training.val_fraction", 0.2, "--training.val_every", 5,
                  "--no-progress").exit_code == 0
    assert (run / checkpoint.BEST).is_dir()
    seen, save = [], checkpoint.save

    def spy(run_dir, *args, **kwargs):
        seen.append((checkpoint.saved_step(run_dir), (run_dir / checkpoint.BEST).is_dir()))
        save(run_dir, *args, **kwargs)

    monkeypatch.setattr(checkpoint, "save", spy)
    assert _train(dataset, "--policy.method", "independent", "--out", run, "--training.steps", 30, "--training.checkpoint_every", 10,
                  "--no-progress").exit_code == 0
    assert seen == [(20, True), (10, False), (20, False)]  # the earlier run's, until the first new one replaces it
    assert checkpoint.saved_step(run) == 30 and not (run / checkpoint.BEST).exists()


def test_a_weight_average_decay_outside_0_1_is_a_usage_error_naming_it(dataset, tmp_path):
    for decay in (0, 1, 1.5):
        result = _train(dataset, "--policy.method", "independent", "--out", tmp_path / "run", "--training.steps", 5,
                        "--training.ema_decay", decay)
        assert result.exit_code == 2 and "training.ema_decay must be in (0, 1)" in result.stderr
        assert not (tmp_path / "run").exists()


def test_too_few_episodes_to_hold_one_out(tmp_path):
    collect("tests.gridworld:GridWorld-v0", 1, out=tmp_path / "one.hdf5", expert_fn=make_grid_expert, progress=False)
    args = (tmp_path / "one.hdf5", "--policy.method", "independent", "--out", tmp_path / "run", "--training.steps", 5, "--no-progress")
    assert "holds out 1 of 1 episode(s)" in _one_line_error(_train(*args, "--training.val_fraction", 0.1))
    assert _train(*args).exit_code == 0  # by default every episode is trained on


def test_python_dash_m_runs_the_command():
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    result = subprocess.run([sys.executable, "-m", "stochact", "train", "--help"], env=env, capture_output=True, text=True)
    assert result.returncode == 0 and "usage: stochact train" in result.stdout and "--resume" in result.stdout

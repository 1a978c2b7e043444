"""`torchrun -m stochact train/eval` with two CPU processes (gloo) against one process with the same global batch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import stochact
from stochact.data.collect import collect
from stochact.data.hdf5 import load_demonstrations
from tests.gridworld import make_grid_expert

pytestmark = pytest.mark.slow  # trains heads to convergence or starts processes: the slow tier

ROOT = Path(__file__).resolve().parents[2]
STEPS, BATCH = 6, 16
TOLERANCE = 1e-5
"""Largest weight difference allowed after STEPS Adam steps (lr 1e-3): the two processes' averaged gradient
differs from one process's only by float rounding."""


def _torchrun(*args, timeout: float = 240) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT)]), "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "stochact"]
    result = subprocess.run(
        [*command, *map(str, args)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return result


@pytest.fixture(scope="module")
def grid_data(tmp_path_factory):
    path = tmp_path_factory.mktemp("dist") / "grid.hdf5"
    collect("tests.gridworld:GridWorld-v0", 6, out=path, expert_fn=make_grid_expert, progress=False)
    return path


def test_two_processes_train_like_one_with_the_same_global_batch(grid_data, tmp_path):
    run = tmp_path / "run"
    result = _torchrun("train", grid_data, "--policy.method", "independent", "--training.steps", STEPS, "--training.batch_size", BATCH,
                       "--training.val_fraction", 0, "--out", run, "--no-progress")
    assert result.stdout.count("trained independent") == 1  # rank 0 alone reports and writes
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 2  # steps 0 and STEPS - 1

    demos, info = load_demonstrations(grid_data)
    single = stochact.make_policy("independent", info.observation_space, info.action_space, seed=0)
    stochact.train(single, demos, steps=STEPS, batch_size=BATCH, seed=0, progress=False)
    distributed = stochact.load_policy(run)
    initial = stochact.make_policy("independent", info.observation_space, info.action_space, seed=0).state_dict()
    for name, expected in single.state_dict().items():
        got = distributed.state_dict()[name]
        torch.testing.assert_close(got, expected, atol=TOLERANCE, rtol=0, msg=name)
        if name.endswith("weight"):
            assert not torch.equal(expected, initial[name]), f"{name} did not train"

    _torchrun("eval", run, "--episodes", 5, "--seed", 3, "--num-envs", 1, "--no-fidelity", "--no-diagnose", "--no-progress")
    report = json.loads((run / "eval.json").read_text())
    assert report["episodes"] == 5
    assert [(r["episode"], r["seed"]) for r in report["records"]] == [(i, 3 + i) for i in range(5)]


def test_a_gan_with_two_optimisers_stays_in_sync(grid_data, tmp_path):
    # train() compares the processes' weights after the first step and fails if any optimiser skipped averaging.
    _torchrun("train", grid_data, "--policy.method", "gan", "--training.steps", 2, "--training.batch_size", 8, "--out", tmp_path / "gan",
              "--no-progress")
    assert (tmp_path / "gan" / "model.safetensors").is_file()

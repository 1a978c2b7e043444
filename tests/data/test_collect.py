"""Collecting demonstrations: seeding, metadata, failures, a real task, and an interrupted CLI run."""

from __future__ import annotations

import signal
import subprocess
import sys

import gymnasium
import h5py
import numpy as np
import pytest

from stochact.data.collect import collect, expert_seed
from stochact.data.hdf5 import load_demonstrations
from tests.gridworld import GridExpert, make_grid_expert

pytestmark = pytest.mark.robotics


GRID = "tests.gridworld:GridWorld-v0"


def test_episodes_are_seeded_recorded_and_reproducible(tmp_path):
    summary = collect(GRID, 8, seed=100, out=tmp_path / "a.hdf5", expert_fn=make_grid_expert, progress=False)
    collect(GRID, 8, seed=100, out=tmp_path / "b.hdf5", expert_fn=make_grid_expert, progress=False)
    demos, info = load_demonstrations(tmp_path / "a.hdf5")
    again, _ = load_demonstrations(tmp_path / "b.hdf5")
    np.testing.assert_array_equal(demos.actions, again.actions)

    assert summary.episodes == summary.successes == summary.attempts == 8
    assert [e.seed for e in info.episodes] == list(range(100, 108))
    assert all(e.success and e.source == "scripted" for e in info.episodes)
    assert {e.mode for e in info.episodes} == {"right", "up"}  # both modes demonstrated in 8 episodes
    assert sum(summary.modes.values()) == 8 and len(demos) == summary.samples == 8 * 6
    assert info.env_name == GRID and info.spaces_from == "file"
    # The observation stored with each action is the one it was taken in: every episode starts at (0, 0)
    # and its first action is the mode's move.
    for episode in info.episodes:
        np.testing.assert_array_equal(demos.observations[episode.start], [0, 0])
        assert tuple(demos.actions[episode.start]) == ((1, 0) if episode.mode == "right" else (0, 1))
    with h5py.File(tmp_path / "a.hdf5") as file:  # robomimic's next_obs: where each action led, the goal last
        demo = file["data/demo_0"]
        np.testing.assert_array_equal(demo["next_obs/observation"][()], demo["obs/observation"][()] + demo["actions"][()])


def test_expert_seed_is_a_separate_stream():
    assert expert_seed(0) != 0 and expert_seed(0) != expert_seed(1)
    assert expert_seed(5) == expert_seed(5)


class _ClumsyExpert(GridExpert):
    """Takes the diagonal (a collision) at the start half of the time."""

    def action_distribution(self):
        if (self.env.pos == 0).all():
            return {(1, 0): 0.25, (0, 1): 0.25, (1, 1): 0.5}
        return super().action_distribution()


def test_require_success_skips_failed_demonstrations(tmp_path):
    clumsy = lambda env, seed: _ClumsyExpert(env, seed)  # noqa: E731
    summary = collect(GRID, 5, seed=0, out=tmp_path / "d.hdf5", expert_fn=clumsy, progress=False, require_success=True)
    _, info = load_demonstrations(tmp_path / "d.hdf5")
    assert all(e.success for e in info.episodes) and len(info.episodes) == 5
    assert summary.attempts > 5  # some seeds failed and were used up
    assert [e.seed for e in info.episodes] == sorted(e.seed for e in info.episodes)

    kept = collect(GRID, 6, seed=0, out=tmp_path / "all.hdf5", expert_fn=clumsy, progress=False)
    assert kept.successes < 6 == kept.episodes  # without require_success failures are stored, flagged
    with pytest.raises(ValueError, match="succeeded in only"):
        collect(GRID, 5, out=tmp_path / "e.hdf5", expert_fn=clumsy, progress=False, require_success=True, max_attempts=5)


class _DeclaringExpert(GridExpert):
    """Names a mode of its own, which the env's reported mode overrides."""

    mode = "declared"


def test_the_env_s_mode_wins_over_the_demonstrator_s(tmp_path):
    declaring = lambda env, seed: _DeclaringExpert(env, seed)  # noqa: E731
    collect(GRID, 4, seed=0, out=tmp_path / "m.hdf5", expert_fn=declaring, progress=False)
    _, info = load_demonstrations(tmp_path / "m.hdf5")
    assert {e.mode for e in info.episodes} <= {"right", "up"}


def test_collects_a_benchmark_task_with_its_registered_demonstrator(tmp_path):
    summary = collect("stochact/DriveStraight-v0", 2, seed=0, out=tmp_path / "car.hdf5", progress=False)
    demos, info = load_demonstrations(tmp_path / "car.hdf5")
    env = gymnasium.make("stochact/DriveStraight-v0")
    assert info.observation_space == env.observation_space and info.action_space == env.action_space
    assert demos.actions.dtype == np.float32 and demos.observations.shape == (summary.samples, 8)
    assert all(e.mode in env.unwrapped.MODES for e in info.episodes if e.success)


def test_bad_arguments(tmp_path):
    with pytest.raises(ValueError, match="unknown task 'stochact/Nope-v0'"):
        collect("stochact/Nope-v0", 1, out=tmp_path / "x.hdf5", progress=False)
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        collect(GRID, 0, out=tmp_path / "x.hdf5", expert_fn=make_grid_expert)
    with pytest.raises(ValueError, match="no demonstrator"):
        collect(GRID, 1, out=tmp_path / "x.hdf5", progress=False)  # GridWorld has no registered expert


def test_expert_options_are_recorded_and_a_bad_one_leaves_the_file_alone(tmp_path):
    out = tmp_path / "pick.hdf5"
    options = {"P_PICK_OVERSHOOT": 0.0, "P_PLACE_OVERSHOOT": 0.0}
    collect("stochact/PickPlace-v0", 2, out=out, env_kwargs={"obs_mode": "state"}, progress=False, expert_options=options)
    demos, info = load_demonstrations(out)
    assert info.env_args["expert_options"] == options
    before = out.read_bytes()
    with pytest.raises(ValueError, match="no setting 'NOPE'"):
        collect("stochact/PickPlace-v0", 1, out=out, progress=False, expert_options={"NOPE": 1})
    assert out.read_bytes() == before
    collect("stochact/PickPlace-v0", 1, out=tmp_path / "plain.hdf5", env_kwargs={"obs_mode": "state"}, progress=False)
    assert "expert_options" not in load_demonstrations(tmp_path / "plain.hdf5")[1].env_args


def test_sigint_during_cli_collection_keeps_finished_episodes(tmp_path):
    out = tmp_path / "line.hdf5"
    command = [sys.executable, "-c", "from stochact.cli import app; app()", "collect", "stochact/LineFollow-v0",
               "--episodes", "200", "--out", str(out)]
    # A shell's background job ignores SIGINT, and the child would inherit that: give it the default back.
    default_sigint = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
    process = subprocess.Popen(command, stderr=subprocess.PIPE, preexec_fn=default_sigint)
    try:
        seen = b""
        while b"| 2/200" not in seen:  # tqdm's bar on stderr: two episodes written
            chunk = process.stderr.read1(4096)
            assert chunk, f"collection ended early: {seen.decode(errors='replace')[-500:]}"
            seen += chunk
        process.send_signal(signal.SIGINT)
        _, rest = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 130
    assert b"interrupted:" in rest and b"Traceback" not in rest
    _, info = load_demonstrations(out)
    assert len(info.episodes) >= 2
    with h5py.File(out) as file:
        assert file["data"].attrs["total"] == sum(e.length for e in info.episodes)

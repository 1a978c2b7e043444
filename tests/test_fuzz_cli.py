"""Hostile arguments for every `stochact` command that works on files: non-finite floats, huge integers, deeply
nested and wrongly typed JSON, unknown names. Each must end in exit 0 with a correct result, in exit 1 with a single
`error: ...` line, or in click's own usage error (exit 2, for a value that is not a number at all or breaks a
declared bound), never in a traceback. Run in-process, each case with a budget of a few steps."""

from __future__ import annotations

import traceback

import pytest
from typer.testing import CliRunner

from stochact.cli import MAX_JSON_DEPTH, app

runner = CliRunner()
TASK = "stochact/DriveStraight-v0"

NON_FINITE = ("nan", "inf", "-inf", "1e400")
HUGE = (str(2**64), str(10**30), "20000000")
BAD_SEEDS = (str(2**64), str(10**30), str(2**32), "-1")
DEEP_JSON = ("[" * 100_000 + "]" * 100_000, '{"a": ' * 5_000 + "1" + "}" * 5_000,
             '{"a": ' * (MAX_JSON_DEPTH + 1) + "1" + "}" * (MAX_JSON_DEPTH + 1))
WRONG_JSON = ("[1]", '"x"', "null", "1e400", "{", '{"a": NaN}', "{}" * 3)
POLICY_OPTIONS = (
    ["--policy.head.hidden_sizes"], ["--policy.head.hidden_sizes", "256x"], ["--policy.head.hidden_sizes", "1e400"],
    ["--policy.head.hidden_sizes", "True"], ["--policy.encoder.trunk_sizes", "-64"], ["--policy.encoder.feature_dim", "0"],
    ["--policy.encoder.feature_dim", "1e400"], ["--policy.encoder.feature_dim", str(10**30)],
    ["--policy.chunking.chunk_size", str(10**30)], ["--policy.encoder.min_obs_std", "nan"],
    ["--policy.encoder.min_obs_std", "-inf"], ["--policy.encoder.cnn", "resnet"], ["--policy.encoder.ignore", "abc"],
    ["--policy.nope", "1"], ["--policy.head.hidden_sizes", "2147483648"],
)


def _invoke(args: list[str]):
    result = runner.invoke(app, args, catch_exceptions=True)
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        trace = "".join(traceback.format_exception(result.exception))
        pytest.fail(f"stochact {' '.join(a[:60] for a in args)} raised:\n{trace}")
    return result


def _outcome(args: list[str]) -> str:
    """'ok', 'error' (exit 1, one `error:` line) or 'usage' (click's own, exit 2); fails on anything else."""
    result = _invoke(args)
    shown = " ".join(a[:60] for a in args)
    assert "Traceback" not in result.output, f"stochact {shown}:\n{result.output}"
    if result.exit_code == 0:
        return "ok"
    if result.exit_code == 2:  # click's usage errors, and those of the run config's options (tyro's)
        assert any(mark in result.output for mark in ("Usage", "Invalid value", "For full helptext")), \
            f"stochact {shown}:\n{result.output}"
        return "usage"
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: "), f"stochact {shown}:\n{result.output}"
    return "error"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    assert _outcome(["collect", TASK, "-n", "2", "--out", str(root / "car.hdf5"), "--no-progress"]) == "ok"
    assert _outcome(["train", str(root / "car.hdf5"), "--policy.method", "independent", "--training.steps", "2", "--out", str(root / "run"),
                     "--no-progress"]) == "ok"
    return root


def _matches(outcome: str, expected: str) -> bool:
    """Whether an outcome is the one a case expects ("refused": an `error:` line or click's usage error)."""
    return outcome == expected or (expected == "refused" and outcome in ("error", "usage"))


def _train_cases() -> list[tuple[list[str], str]]:
    """(extra arguments of `train`, the outcome they must have)."""
    cases: list[tuple[list[str], str]] = []
    for option in ("--training.lr", "--training.ema_decay", "--training.val_fraction"):
        cases += [([option, value], "refused") for value in NON_FINITE]
    cases += [(["--training.batch_size", value], "refused") for value in HUGE]
    cases += [(["--training.seed", value], "refused") for value in BAD_SEEDS]
    cases += [(["--training.checkpoint_every", value], "ok") for value in HUGE]
    cases += [(["--training.val_every", value], "ok") for value in HUGE]
    cases += [(option, "refused") for option in POLICY_OPTIONS]
    cases += [(["--policy.head.hidden_sizes", "8", "--policy.encoder.trunk_sizes"], "ok")]
    cases += [(["--data.memory_budget", value], "error") for value in ("nan", "-5G", "1e400G", "lots")]
    cases += [(["--policy.method", "telepathy"], "error"), (["--training.lr", "0"], "refused"), (["--training.lr", "1e30"], "error")]
    return cases


def test_train(run, tmp_path):
    data = str(run / "car.hdf5")
    failures = []
    for i, (extra, expected) in enumerate(_train_cases()):
        args = ["train", data, "--policy.method", "independent", "--training.steps", "2", "--out", str(tmp_path / f"r{i}"), "--no-progress",
                *extra]
        outcome = _outcome(args)
        if not _matches(outcome, expected):
            failures.append(f"{' '.join(a[:40] for a in extra)}: {outcome}, expected {expected}")
    assert not failures, "\n".join(failures)


def test_eval(run):
    directory = str(run / "run")
    base = ["eval", directory, "-n", "1", "--num-envs", "1", "--no-progress", "--no-diagnose"]
    cases: list[tuple[list[str], str]] = [(["--success-reward", value], "refused") for value in NON_FINITE]
    cases += [(["--seed", value], "error") for value in BAD_SEEDS]
    cases += [(["--num-envs", value, "--no-fidelity"], "ok") for value in HUGE]
    cases += [(["--max-steps", value, "--no-fidelity"], "ok") for value in HUGE]
    for option in ("--env-kwargs", "--expert-options"):
        cases += [([option, value], "error") for value in (*DEEP_JSON, *WRONG_JSON)]
    cases += [(["--expert-options", '{"NOPE": 1}'], "error"), (["--expert-options", '{"SPEED": NaN}'], "error")]
    cases += [(["--env", "stochact/Nope-v0"], "error"), (["--env", "nope"], "error"), (["--success-key", "nope"], "error")]
    failures = [
        f"{' '.join(a[:40] for a in extra)}: {outcome}, expected {expected}"
        for extra, expected in cases
        if not _matches(outcome := _outcome([*base, *extra]), expected)
    ]
    assert not failures, "\n".join(failures)


def test_collect_analyze_export_reproduce(run, tmp_path):
    out = str(tmp_path / "d.hdf5")
    cases: list[tuple[list[str], str]] = []
    for option in ("--env-kwargs", "--expert-options"):
        cases += [(["collect", TASK, "-n", "1", "--out", out, option, value], "error") for value in (*DEEP_JSON, *WRONG_JSON)]
    cases += [(["collect", TASK, "-n", "1", "--out", out, "--success-reward", value], "refused") for value in NON_FINITE]
    cases += [(["collect", TASK, "-n", "1", "--out", out, "--seed", value], "error") for value in BAD_SEEDS]
    cases += [(["collect", "nope", "-n", "1", "--out", out], "error"), (["collect", TASK, "-n", "0", "--out", out], "usage")]
    data = str(run / "car.hdf5")
    cases += [(["analyze", str(tmp_path / "missing.hdf5")], "error"), (["analyze", str(tmp_path)], "error")]
    cases += [(["export", data, "--format", "nope", "--out", str(tmp_path / "e0")], "error")]
    cases += [(["export", data, "--fps", value, "--out", str(tmp_path / f"e{i}")], "error") for i, value in enumerate(HUGE)]
    cases += [(["reproduce", "--tasks", "nope", "--out", str(tmp_path / "rep")], "error")]
    cases += [(["reproduce", "--methods", "telepathy", "--out", str(tmp_path / "rep")], "error")]
    cases += [(["reproduce", "--arm-obs", "sonar", "--out", str(tmp_path / "rep")], "error")]
    failures = [
        f"{' '.join(a[:40] for a in args)}: {outcome}, expected {expected}"
        for args, expected in cases
        if not _matches(outcome := _outcome(args), expected)
    ]
    assert not failures, "\n".join(failures)

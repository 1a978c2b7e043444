"""The reproduction report's styles: mode shares of successes beside the demonstrations', mode switches beside
the demonstrator's, and the figure that shows the shares."""

from __future__ import annotations

import json

from stochact.experiments.report import aggregate, write_report
from stochact.experiments.reproduce import TASKS

MODES = ("slow", "medium", "fast")


def _cell(method, seed, modes, switches, demonstrated, demonstrator_switches):
    """One (task, method, seed) entry as the reproduction records it: every episode successful, in `modes`."""
    records = [{"success": True, "mode": mode, "duration_s": 10.0 + i, "mode_switches": s, "path": [[0, 0], [1, 0]]}
               for i, (mode, s) in enumerate(zip(modes, switches))]
    counts = {m: sum(mode == m for mode in modes) for m in MODES}
    result = {"episodes": len(modes), "successes": len(modes), "success_rate": 1.0, "records": records,
              "modes": counts, "failures": {}, "fidelity": None, "train_seconds": 1.0, "seconds": 2.0,
              "demonstration_mode_shares": demonstrated, "demonstrator_mode_switches_mean": demonstrator_switches}
    cell = {"task": "DriveStraight", "method": method, "seed": seed, "steps": 10, "env_kwargs": {}, "policy_kwargs": {}}
    return {"cell": cell, "result": result}


def _results(cells):
    return {"config": {"seeds": 2, "episodes": 4, "arm_obs": "state", "quick": True}, "seconds": 60.0,
            "cells": cells, "analysis": {}}


def test_the_report_puts_mode_shares_and_switches_beside_the_demonstrators(tmp_path):
    demonstrated = {"slow": 0.5, "medium": 0.25, "fast": 0.25}
    cells = [
        _cell("joint", 0, ["slow", "slow", "medium", "fast"], [0, 0, 1, 1], demonstrated, 0.5),
        _cell("joint", 1, ["slow", "medium", "medium", "fast"], [0, 0, 0, 2], {"slow": 0.25, "medium": 0.5, "fast": 0.25}, 0.25),
        _cell("independent", 0, ["medium"] * 4, [3, 3, 3, 3], demonstrated, 0.5),
    ]
    figures = aggregate(cells)["DriveStraight"]
    assert figures["joint"]["mode_shares"] == {"slow": 3 / 8, "medium": 3 / 8, "fast": 2 / 8}
    assert figures["joint"]["demonstration_mode_shares"] == {"slow": 0.375, "medium": 0.375, "fast": 0.25}
    assert figures["joint"]["mode_switches"] == 0.5 and figures["joint"]["demonstrator_mode_switches"] == 0.375
    assert figures["independent"]["mode_shares"] == {"slow": 0.0, "medium": 1.0, "fast": 0.0}

    write_report(tmp_path, _results(cells), TASKS)
    report = (tmp_path / "report.md").read_text()
    assert "## Styles: mode shares of successes and mode switches" in report
    assert "| DriveStraight | joint | slow 37.5% (37.5%), medium 37.5% (37.5%), fast 25.0% (25.0%) | 0.50 (0.38) |" in report
    assert "| DriveStraight | independent | slow 0.0% (50.0%), medium 100.0% (25.0%), fast 0.0% (25.0%) | 3.00 (0.50) |" in report
    assert (tmp_path / "modes.png").stat().st_size > 0
    assert json.loads((tmp_path / "results.json").read_text())["table"]["DriveStraight"]["joint"]["mode_switches"] == 0.5


def test_results_without_styles_or_switches_say_none_and_draw_no_mode_figure(tmp_path):
    cells = [_cell("joint", 0, ["slow", "fast"], [None, None], None, None)]
    figures = aggregate(cells)["DriveStraight"]["joint"]
    assert figures["demonstration_mode_shares"] is None and figures["mode_switches"] is None
    write_report(tmp_path, _results(cells), TASKS)
    assert "| DriveStraight | joint | slow 50.0% (—), medium 0.0% (—), fast 50.0% (—) | — |" in (tmp_path / "report.md").read_text()
    for entry in cells:  # no modes at all: no styles section, no figure
        entry["result"]["modes"] = {}
        for record in entry["result"]["records"]:
            record["mode"] = None
    (tmp_path / "plain").mkdir()
    write_report(tmp_path / "plain", _results(cells), TASKS)
    assert "## Styles" not in (tmp_path / "plain" / "report.md").read_text()
    assert not (tmp_path / "plain" / "modes.png").exists()

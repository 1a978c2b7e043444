"""The reproduction's report: the paper's tables with our figures and intervals beside them, plots, results.json.

Success rates pool every evaluation episode of a (task, method) over its seeds, with a 95% Wilson interval; the
per-seed rates show the spread between training runs. Completion times (line following) are the mean over
successful episodes with a normal-approximation 95% interval of that mean. For tasks whose demonstrators drive in
styles (modes), each style's share of the successes sits beside its share of the demonstrations, and where the env
reports a mode per step, the mode switches per episode beside the demonstrator's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from stochact.evaluation.evaluate import mode_entropy, mode_shares, wilson_interval  # noqa: E402
from stochact.outputs import save_figure, write_text  # noqa: E402

MODE_COLOURS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown"]


def aggregate(cells: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Any]]]:
    """{task: {method: figures}} pooled over seeds."""
    grouped: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for entry in cells:
        grouped.setdefault((entry["cell"]["task"], entry["cell"]["method"]), []).append(entry["result"])
    table: dict[str, dict[str, dict[str, Any]]] = {}
    for (task, method), results in grouped.items():
        episodes = sum(r["episodes"] for r in results)
        successes = sum(r["successes"] for r in results)
        records = [rec for r in results for rec in r["records"]]
        times = np.array([rec["duration_s"] for rec in records if rec["success"]])
        known_modes = tuple(results[0]["modes"])
        failures: dict[str, int] = {}
        for r in results:
            for reason, count in r["failures"].items():
                failures[reason] = failures.get(reason, 0) + count
        fidelity = [r["fidelity"] for r in results if r.get("fidelity")]
        time_half_width = 1.96 * times.std(ddof=1) / math.sqrt(len(times)) if len(times) > 1 else None
        table.setdefault(task, {})[method] = {
            "seeds": len(results),
            "episodes": episodes,
            "successes": successes,
            "success_rate": successes / episodes,
            "success_ci95": list(wilson_interval(successes, episodes)),
            "success_per_seed": [r["success_rate"] for r in results],
            "time_mean_s": float(times.mean()) if len(times) else None,
            "time_ci95": [float(times.mean() - time_half_width), float(times.mean() + time_half_width)] if time_half_width else None,
            "failures": failures,
            "modes": {m: sum(r["modes"].get(m, 0) for r in results) for m in known_modes},
            "mode_entropy": mode_entropy([rec["mode"] for rec in records if rec["success"]], known_modes),
            "fidelity_metric": fidelity[0]["metric"] if fidelity else None,
            "fidelity": float(np.mean([f["mean"] for f in fidelity])) if fidelity else None,
            "off_support": float(np.mean([f["off_support_rate"] for f in fidelity])) if fidelity and fidelity[0]["off_support_rate"] is not None else None,
            "train_seconds": float(np.mean([r["train_seconds"] for r in results])),
            **_style_figures(results, records, known_modes),
        }
    return table


def _style_figures(results: list[dict[str, Any]], records: list[dict[str, Any]], known_modes: tuple[str, ...]) -> dict[str, Any]:
    """Mode shares of the successes pooled over seeds, the demonstrations' (the mean of each seed's dataset),
    and mean mode switches per episode, the policy's over all its episodes and the demonstrator's; None where
    the results hold none."""
    counts = {m: sum(r["modes"].get(m, 0) for r in results) for m in known_modes}
    demonstrated = [r["demonstration_mode_shares"] for r in results if r.get("demonstration_mode_shares")]
    switches = [rec["mode_switches"] for rec in records if rec.get("mode_switches") is not None]
    demonstrator = [r["demonstrator_mode_switches_mean"] for r in results if r.get("demonstrator_mode_switches_mean") is not None]
    return {
        "mode_shares": mode_shares(counts),
        "demonstration_mode_shares": {m: float(np.mean([d.get(m, 0.0) for d in demonstrated])) for m in known_modes} if demonstrated else None,
        "mode_switches": float(np.mean(switches)) if switches else None,
        "demonstrator_mode_switches": float(np.mean(demonstrator)) if demonstrator else None,
    }


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f}%"


def _success_cell(figures: dict[str, Any]) -> str:
    low, high = figures["success_ci95"]
    return f"{_pct(figures['success_rate'])} [{100 * low:.0f}, {100 * high:.0f}]"


def _num(value: float | None, digits: int = 2) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _image_size(results: dict[str, Any]) -> str:
    """" (64x64 px)" for a run from pixels, per task where the sizes differ, with any random-shift augmentation."""
    if results["config"]["arm_obs"] != "image":
        return ""
    sizes, shifts = {}, {}
    for entry in results["cells"]:
        cell = entry["cell"]
        if cell["env_kwargs"].get("obs_mode") == "image":
            sizes[cell["task"]] = cell["env_kwargs"].get("image_size", 64)
            if cell["policy_kwargs"].get("random_shift"):
                shifts[cell["task"]] = cell["policy_kwargs"]["random_shift"]
    if not sizes:
        return ""
    if len(set(sizes.values())) == 1:
        size = next(iter(sizes.values()))
        text = f"{size}x{size} px"
    else:
        text = ", ".join(f"{task} {size}x{size} px" for task, size in sizes.items())
    if shifts:
        text += "; random shift " + ", ".join(f"{task} {shift} px" for task, shift in shifts.items())
    return f" ({text})"


def _diagnostics_rows(task: str, methods: dict[str, dict[str, Any]]) -> list[str]:
    rows = []
    for method, f in methods.items():
        seeds = ", ".join(f"{100 * s:.0f}%" for s in f["success_per_seed"])
        failures = ", ".join(f"{k} {v}" for k, v in sorted(f["failures"].items())) or "—"
        modes = ", ".join(f"{k} {v}" for k, v in f["modes"].items()) or "—"
        fidelity = f"{_num(f['fidelity'], 3)} / {_pct(f['off_support'])}" if f["fidelity"] is not None else "—"
        rows.append(f"| {task} | {method} | {seeds} | {_num(f['mode_entropy'])} ({modes}) | {fidelity} | {failures} |")
    return rows


def markdown(table: dict[str, dict[str, dict[str, Any]]], tasks: dict[str, Any], results: dict[str, Any]) -> str:
    config = results["config"]
    per_task = {e["cell"]["task"]: e["cell"]["steps"] for e in results["cells"]}
    steps = ", ".join(f"{task} {n}" for task, n in per_task.items())
    lines = [
        "# stochact reproduction report",
        "",
        f"Configuration: {config['seeds']} seed(s) x {config['episodes']} evaluation episodes per (task, method), "
        f"training steps {steps}, arm observations `{config['arm_obs']}`{_image_size(results)}{' (quick mode)' if config['quick'] else ''}. "
        f"This invocation took {results['seconds'] / 60:.1f} min (finished cells are reused); the cells' training and "
        f"evaluation add up to {sum(e['result']['seconds'] for e in results['cells']) / 60:.0f} process-minutes. Ours: success pooled over seeds with a 95% Wilson interval "
        "[low, high]; the paper ran 10 trials per method.",
        "",
    ]
    methods = list(dict.fromkeys(m for t in table.values() for m in t))

    if "DriveStraight" in table:
        lines += ["## Table I: driving the RC car straight (success rate)", "", "| Method | Paper | Ours [95% CI] |", "|---|---|---|"]
        for m in methods:
            if m in table["DriveStraight"]:
                paper = tasks["DriveStraight"].paper.get(m)
                lines.append(f"| {m} | {_pct(paper)} | {_success_cell(table['DriveStraight'][m])} |")
        lines.append("")
    if "LineFollow" in table:
        lines += [
            "## Table II: line following (mean time to complete, s)",
            "",
            "| Method | Paper | Ours [95% CI] | Ours: success |",
            "|---|---|---|---|",
        ]
        for m in methods:
            if m in table["LineFollow"]:
                f = table["LineFollow"][m]
                paper = tasks["LineFollow"].paper.get(m)
                ci = f"[{f['time_ci95'][0]:.1f}, {f['time_ci95'][1]:.1f}]" if f["time_ci95"] else ""
                lines.append(f"| {m} | {_num(paper)} | {_num(f['time_mean_s'], 1)} {ci} | {_success_cell(f)} |")
        lines.append("")
    arm = [t for t in ("Reach", "PushPen", "PickPlace") if t in table]
    if arm:
        lines += [
            "## Table III: robot arm (success rate)",
            "",
            "| Method | " + " | ".join(f"{t} paper | {t} ours [95% CI]" for t in arm) + " |",
            "|---|" + "---|---|" * len(arm),
        ]
        for m in methods:
            cells = []
            for t in arm:
                f = table[t].get(m)
                cells += [_pct(tasks[t].paper.get(m)), _success_cell(f) if f else "—"]
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        "## Diagnostics: mode collapse and joint fidelity",
        "",
        "Mode entropy: the normalised entropy of the demonstrated modes that successful rollouts followed (1 = all "
        "modes used evenly, 0 = one mode: mode collapse). Fidelity: the distance between the policy's joint action "
        "distribution and the demonstrator's on states the policy visits (total variation, or energy distance for the "
        "car) and the share of the policy's actions the demonstrator never takes there.",
        "",
        "| Task | Method | Success per seed | Mode entropy (successes per mode) | Fidelity / off-support | Failures |",
        "|---|---|---|---|---|---|",
    ]
    for task, methods_of_task in table.items():
        lines += _diagnostics_rows(task, methods_of_task)
    lines += _style_rows(table)
    lines += ["", "## Are the demonstrations stochastic? (`stochact analyze` on the seed-0 demonstrations)", ""]
    for task, analysis in results["analysis"].items():
        lines.append(f"- **{task}**: {analysis['verdict']}")
    lines += [
        "",
        "## Figures",
        "",
        "- `success.png`: success rate per task and method with 95% intervals; the paper's figure as a black marker.",
        "- `paths_<task>.png`: evaluation paths of seed 0, coloured by the mode each rollout followed.",
        "- `modes.png`: each style's share of the successes per method beside the demonstrations' (tasks with styles).",
        "- `analysis/<task>/`: per-dimension histograms of the demonstrated actions (for DriveStraight, the paper's "
        "left and right PWM histograms).",
        "",
    ]
    return "\n".join(lines)


def _style_rows(table: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    """The styles section: per task with modes, each method's share of successes per mode beside the
    demonstrations', and mode switches per episode beside the demonstrator's where the env reports them."""
    styled = {task: methods for task, methods in table.items() if any(f["modes"] for f in methods.values())}
    if not styled:
        return []
    lines = [
        "",
        "## Styles: mode shares of successes and mode switches",
        "",
        "Each mode's share of the successful rollouts, with the demonstrations' share in parentheses: a policy that "
        "reproduces the demonstrators' styles matches them. Switches: how often the per-step mode changed per "
        "episode, the demonstrator's in parentheses (— where the env reports no per-step mode).",
        "",
        "| Task | Method | Share of successes per mode (demonstrations) | Mode switches per episode (demonstrator) |",
        "|---|---|---|---|",
    ]
    for task, methods in styled.items():
        for method, f in methods.items():
            shares, demonstrated = f.get("mode_shares"), f.get("demonstration_mode_shares")
            cells = []
            for mode in f["modes"]:
                ours = _pct(shares[mode]) if shares else "—"
                cells.append(f"{mode} {ours} ({_pct(demonstrated.get(mode)) if demonstrated else '—'})")
            switches = f.get("mode_switches")
            demonstrator = f.get("demonstrator_mode_switches")
            switch_cell = "—" if switches is None else f"{_num(switches)} ({_num(demonstrator)})"
            lines.append(f"| {task} | {method} | {', '.join(cells)} | {switch_cell} |")
    return lines


def plot_mode_shares(table: dict[str, dict[str, dict[str, Any]]], path: Path) -> bool:
    """Stacked bars per task: each method's share of successes per mode, and the demonstrations' as the first
    bar where known; False (nothing written) when no task has modes."""
    styled = {task: methods for task, methods in table.items() if any(f["modes"] for f in methods.values())}
    if not styled:
        return False
    fig, axes = plt.subplots(1, len(styled), figsize=(1.2 + 2.8 * len(styled), 3.4), squeeze=False)
    for ax, (task, methods) in zip(axes[0], styled.items()):
        modes = list(next(iter(methods.values()))["modes"])
        demonstrated = next((f["demonstration_mode_shares"] for f in methods.values() if f.get("demonstration_mode_shares")), None)
        bars = ([("demonstrations", demonstrated)] if demonstrated else []) + [(m, f.get("mode_shares")) for m, f in methods.items()]
        for x, (label, shares) in enumerate(bars):
            bottom = 0.0
            for i, mode in enumerate(modes):
                share = shares.get(mode, 0.0) if shares else 0.0
                ax.bar(x, share, 0.7, bottom=bottom, color=MODE_COLOURS[i % len(MODE_COLOURS)], edgecolor="white" if label != "demonstrations" else "black")
                bottom += share
        ax.set_xticks(range(len(bars)), [label for label, _ in bars], rotation=45, ha="right", fontsize=8)
        ax.set_ylim(0, 1.0)
        ax.set_title(task, fontsize=9)
        handles = [plt.Rectangle((0, 0), 1, 1, color=MODE_COLOURS[i % len(MODE_COLOURS)], label=mode) for i, mode in enumerate(modes)]
        ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    axes[0][0].set_ylabel("share of successes")
    fig.suptitle("Styles of the successful rollouts (no bar: no successes)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return True


def plot_success(table: dict[str, dict[str, dict[str, Any]]], tasks: dict[str, Any], path: Path) -> None:
    names = list(table)
    methods = list(dict.fromkeys(m for t in table.values() for m in t))
    width = 0.8 / len(methods)
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(names), 3.6))
    for i, method in enumerate(methods):
        xs, ys, errs, papers = [], [], [[], []], []
        for j, task in enumerate(names):
            f = table[task].get(method)
            if f is None:
                continue
            x = j + (i - (len(methods) - 1) / 2) * width
            xs.append(x)
            ys.append(f["success_rate"])
            errs[0].append(max(0.0, f["success_rate"] - f["success_ci95"][0]))  # Wilson bounds can miss the rate by 1 ulp
            errs[1].append(max(0.0, f["success_ci95"][1] - f["success_rate"]))
            paper = tasks[task].paper.get(method) if tasks[task].metric == "success" else None
            papers.append((x, paper))
        ax.bar(xs, ys, width, yerr=errs, capsize=2, label=method)
        for x, paper in papers:
            if paper is not None:
                ax.plot([x], [paper], "k_", markersize=12, markeredgewidth=2)
    ax.set_xticks(range(len(names)), names)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.legend(fontsize=8, ncol=min(4, len(methods)), loc="upper center", bbox_to_anchor=(0.5, -0.12))
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def plot_paths(cells: list[dict[str, Any]], task: str, path: Path) -> bool:
    """Seed-0 rollout paths of each method, coloured by mode; False when the task records no positions."""
    entries = [e for e in cells if e["cell"]["task"] == task and e["cell"]["seed"] == 0]
    if not entries or not any(rec.get("path") for e in entries for rec in e["result"]["records"]):
        return False
    fig, axes = plt.subplots(1, len(entries), figsize=(3.2 * len(entries), 3.2), squeeze=False)
    for ax, entry in zip(axes[0], entries):
        modes = list(entry["result"]["modes"])
        for rec in entry["result"]["records"]:
            if not rec.get("path"):
                continue
            xy = np.array(rec["path"])[:, :2]
            colour = MODE_COLOURS[modes.index(rec["mode"]) % len(MODE_COLOURS)] if rec["mode"] in modes else "grey"
            ax.plot(xy[:, 0], xy[:, 1], color=colour, alpha=0.6 if rec["success"] else 0.3, lw=1, ls="-" if rec["success"] else ":")
        ax.set_title(f"{entry['cell']['method']} ({entry['result']['success_rate']:.0%})", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    handles = [plt.Line2D([], [], color=MODE_COLOURS[i % len(MODE_COLOURS)], label=m) for i, m in enumerate(modes)]
    handles.append(plt.Line2D([], [], color="grey", ls=":", label="failed"))
    fig.legend(handles=handles, fontsize=8, loc="lower center", ncol=len(handles))
    fig.suptitle(f"{task}: evaluation paths (x, y), coloured by mode", fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return True


def write_report(out: Path, results: dict[str, Any], tasks: dict[str, Any]) -> str:
    """Write report.md, results.json and the plots into `out`; returns the markdown tables.

    Drops the rollout paths from `results` once plotted."""
    table = aggregate(results["cells"])
    results["table"] = table
    text = markdown(table, tasks, results)
    write_text(out / "report.md", text)
    plot_success(table, tasks, out / "success.png")
    plot_mode_shares(table, out / "modes.png")
    for task in table:
        plot_paths(results["cells"], task, out / f"paths_{task}.png")
    # Every figure, without the per-step paths (tens of MB; each cell's eval.json keeps them).
    for entry in results["cells"]:
        for record in entry["result"]["records"]:
            record.pop("path", None)
    write_text(out / "results.json", json.dumps(results, indent=2))
    return text[text.index("## Table") if "## Table" in text else 0 : text.index("## Diagnostics")]

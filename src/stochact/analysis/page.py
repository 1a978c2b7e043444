"""`stochact analyze`'s one-page report: the verdict in words, the dependence matrix as a heat map, the
marginal histograms, all in one self-contained HTML file (images inlined) that opens in any browser."""

from __future__ import annotations

import base64
import html
import os
from pathlib import Path

import numpy as np

from stochact.analysis.stochasticity import StochasticityReport
from stochact.outputs import save_figure, write_text

REPORT_FILE = "report.html"
HEATMAP_FILE = "dependence.png"


def headline(report: StochasticityReport) -> str:
    """What the numbers mean for choosing a model, in one sentence."""
    if report.stochastic_answer == "cannot tell":
        return (f"This data cannot tell whether the demonstrations are stochastic given the observation: "
                f"{report.undecided}.")
    if report.stochastic_answer == "no":
        return ("The demonstrations are deterministic given the observation: one action per state, so a "
                "deterministic policy is enough.")
    if report.independence_answer == "not applicable":
        return ("The demonstrations are stochastic given the observation (several actions per state); with one "
                "action dimension any head that models a distribution over it will do.")
    if report.independence_answer == "violated":
        return ("The demonstrations are stochastic given the observation and their action dimensions depend on "
                "each other: sampling each dimension independently mixes modes, so use a joint model "
                "(autoregressive, variational or GAN).")
    if report.independence_answer == "cannot tell":
        return (f"The demonstrations are stochastic given the observation; whether their action dimensions depend on "
                f"each other this data cannot tell: {report.undecided}. A joint model (autoregressive) is the safe "
                "choice.")
    return ("The demonstrations are stochastic given the observation, but their action dimensions are independent "
            "given it: independent per-dimension heads suffice.")


def dependence_matrix(report: StochasticityReport) -> np.ndarray:
    """(D, D) excess conditional mutual information (observed minus shuffle null, nats) of each pair; 0 on the diagonal."""
    matrix = np.zeros((report.action_dims, report.action_dims))
    for pair in report.pairs:
        matrix[pair.i, pair.j] = matrix[pair.j, pair.i] = pair.mi.excess
    return matrix


def plot_dependence(report: StochasticityReport, path: Path, names: list[str] | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    matrix = dependence_matrix(report)
    labels = names or [f"a{d}" for d in range(report.action_dims)]
    dependent = {(p.i, p.j) for p in report.pairs if p.mi.dependent}
    size = 1.2 + 0.6 * report.action_dims
    fig, ax = plt.subplots(figsize=(size + 1.2, size), dpi=100)
    image = ax.imshow(matrix, cmap="viridis", vmin=0.0, vmax=max(float(matrix.max()), 1e-3))
    for i in range(report.action_dims):
        for j in range(report.action_dims):
            if i != j:
                mark = "*" if (min(i, j), max(i, j)) in dependent else ""
                ax.text(j, i, f"{matrix[i, j]:.2f}{mark}", ha="center", va="center", color="w", fontsize=8)
    ax.set_xticks(range(len(labels)), labels)
    ax.set_yticks(range(len(labels)), labels)
    ax.set_title("I(a_i; a_j | o) above shuffle null (nats)\n* dependent", fontsize=9)
    fig.colorbar(image, ax=ax, fraction=0.046)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return path


def write_report(
    report: StochasticityReport, out_dir: str | os.PathLike, dataset: str, names: list[str] | None = None
) -> Path:
    """Write report.html (and dependence.png) to `out_dir`, inlining `report.figures` (the histograms)."""
    out_dir = Path(out_dir)
    figures = []
    if report.action_dims > 1:
        figures.append(("Dependence between action dimensions", plot_dependence(report, out_dir / HEATMAP_FILE, names)))
    figures += [(f"Marginal of {Path(f).stem.replace('marginal_', 'action dimension ')}", Path(f)) for f in report.figures]
    images = "\n".join(
        f'<figure><img alt="{html.escape(title)}" src="data:image/png;base64,{base64.b64encode(path.read_bytes()).decode()}">'
        f"<figcaption>{html.escape(title)}</figcaption></figure>"
        for title, path in figures
    )
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>stochact analyze: {html.escape(dataset)}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em}}
.verdict{{font-size:1.2em;padding:.8em;background:#eef3fb;border-left:4px solid #36c}}
figure{{display:inline-block;margin:.5em}} pre{{background:#f6f6f6;padding:.8em;overflow-x:auto}}</style></head>
<body><h1>Is this dataset multimodal?</h1><p>{html.escape(dataset)}: {report.samples} samples, {report.action_dims} action dimensions.</p>
<p class="verdict">{html.escape(headline(report))}</p>
<pre>{html.escape(report.verdict)}</pre>
{images}
<p>Method and every number: stochasticity.json beside this page.</p></body></html>
"""
    return write_text(out_dir / REPORT_FILE, page)

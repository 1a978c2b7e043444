"""Action chunks on our tasks: each head trained to predict 4 actions per observation and executing all 4, beside
the same head predicting one (the committed reproduction's cells).

    python benchmarks/bench_chunking.py                        # 3 arm tasks x 4 methods x 3 seeds x 50 episodes
    python benchmarks/bench_chunking.py --tasks DriveStraight,LineFollow    # the car (LineFollow: also the time)
    python benchmarks/bench_chunking.py --methods flow --seeds 1 --chunk '{"chunk_size": 8, "temporal_ensemble": 0.01}'

Every cell is a reproduction cell (`stochact.experiments.reproduce`: the same demonstrations, seeds, training budget and
evaluation episodes) with the chunk options added to its policy options, so the one-step figures it prints beside
each chunked one are the committed reproduction's (docs/results/results.json, and docs/results/beyond/ for the
methods beyond the paper). Prints one JSON line per cell, then one per (task, method): chunked and one-step success
pooled over seeds with 95% Wilson intervals.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results"
ONE_STEP = (RESULTS / "results.json", RESULTS / "beyond" / "results.json", RESULTS / "beyond" / "joint" / "results.json")


def run_one(out: str, cell) -> dict:
    from stochact.experiments.reproduce import ensure_dataset, run_cell

    record = run_cell(Path(out), cell, ensure_dataset(Path(out), cell))
    return {"task": cell.task, "method": cell.method, "seed": cell.seed, "successes": record["successes"],
            "episodes": record["episodes"], "success_rate": record["success_rate"], "failures": record["failures"],
            "completion_time_mean_s": record["completion_time_mean_s"], "train_s": round(record["train_seconds"], 1)}


def one_step_cells() -> dict[tuple[str, str], list[dict]]:
    """The committed one-step cells, per (task, method), as records `peer_robomimic.pooled` takes."""
    from peer_robomimic import our_heads

    cells: dict[tuple[str, str], list[dict]] = {}
    for path in ONE_STEP:
        results = json.loads(path.read_text())
        for task in {entry["cell"]["task"] for entry in results["cells"]}:
            for method, records in our_heads(task, results).items():
                cells.setdefault((task, method), []).extend(records)
    return cells


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="Reach,PushPen,PickPlace")
    parser.add_argument("--methods", default="independent,autoregressive,variational,flow")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--chunk", default='{"chunk_size": 4}', help="JSON chunk options (stochact.model.chunking.ChunkConfig).")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", type=Path, default=None, help="Also write the JSON lines here.")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from peer_robomimic import pooled
    from stochact.experiments.reproduce import ReproduceConfig, plan

    chunk = json.loads(args.chunk)
    config = ReproduceConfig(tasks=tuple(args.tasks.split(",")), methods=tuple(args.methods.split(",")), seeds=args.seeds, fidelity=False)
    cells = [dataclasses.replace(c, policy_kwargs={**c.policy_kwargs, **chunk}) for c in plan(config)]
    lines = []

    def emit(record: dict) -> None:
        print(json.dumps(record), flush=True)
        lines.append(record)

    with tempfile.TemporaryDirectory() as out, ProcessPoolExecutor(args.workers) as pool:
        chunked = [future.result() for future in [pool.submit(run_one, out, c) for c in cells]]
    for record in chunked:
        emit({**record, "chunk": chunk})
    baseline = one_step_cells()
    eval_seeds = {cell.eval_seed for cell in cells}
    for task in config.tasks:
        for method in config.methods:
            stats = pooled([r for r in chunked if r["task"] == task and r["method"] == method])
            summary = {"task": task, "method": method, "chunk": chunk, "success": stats["success"], "ci95": stats["ci95"],
                       "completion_time_s": stats["completion_time_s"]}
            before = [r for r in baseline.get((task, method), []) if r["eval_seed"] in eval_seeds]
            if before:
                stats = pooled(before)
                summary |= {"one_step_success": stats["success"], "one_step_ci95": stats["ci95"],
                            "one_step_completion_time_s": stats["completion_time_s"]}
            emit(summary)
    if args.out is not None:
        args.out.write_text("".join(json.dumps(line) + "\n" for line in lines))


if __name__ == "__main__":
    main()

"""The dataset doctor (`stochact analyze`) against the truth, from pixels and from state.

Every case's demonstrator knows its action distribution, so the right answers are known:

- our five tasks, with the reproduction's demonstration counts (`stochact.experiments.reproduce.TASKS`): every demonstrator
  makes choices whose joint is not the product of its marginals (Reach's corner: down, right or over; PushPen's
  switch of tip with the fork closing; PickPlace's overshoot with the fingers; the car's matched motors), so the
  truth is "stochastic" and "violated". The arm tasks run from the 150 px camera image (with the end-effector
  position and gripper, the tasks' default observation) and from the object state; the car's observation is its
  8 line sensors, given as they are and drawn as an image (one blob per sensor);
- 20 random categorical joints (`stochact.data.random_joints`), their one-hot observation drawn as an image (one
  coloured blob per observation, with pixel noise so that no two frames are equal): "stochastic" where some
  observation has more than one joint action, "violated" where some observation's joint is not the product of
  its marginals.

A "cannot tell" is honest, not wrong; a wrong answer is a confident one that disagrees with the truth. Prints one
JSON line per case and a summary line; `--out` also writes them (docs/results/doctor.jsonl):

    MUJOCO_GL=egl python benchmarks/bench_doctor.py --data /tmp/doctor-data --out docs/results/doctor.jsonl

Fetch (gymnasium_robotics) runs only where a venv exists at /tmp/stochact-robotics; otherwise it is reported
as skipped.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

from stochact.analysis.stochasticity import analyze
from stochact.data.collect import collect
from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import load_demonstrations
from stochact.data.random_joints import random_categorical_joint
from stochact.experiments.reproduce import TASKS

BLOB_IMAGE = 48
"""Side (px) of the images the blob rendering draws."""
PIXEL_NOISE = 8.0
"""Std of the Gaussian pixel noise (0-255 scale) added to every blob image."""
RANDOM_EPISODES = 15
RANDOM_SAMPLES = 1500
"""Samples of each random problem, dealt into `RANDOM_EPISODES` episodes of consecutive samples."""


def blob_images(values: np.ndarray, seed: int) -> np.ndarray:
    """(N, M) values in [0, 1] -> (N, BLOB_IMAGE, BLOB_IMAGE, 3) uint8: entry m is a square of its own colour at
    its own place, as bright as its value, over pixel noise."""
    n, m = values.shape
    cells = math.ceil(math.sqrt(m))
    side = BLOB_IMAGE // cells
    colours = np.array([[230, 60, 60], [60, 200, 60], [60, 90, 230], [220, 200, 40], [200, 60, 200], [40, 200, 200]])
    images = np.zeros((n, BLOB_IMAGE, BLOB_IMAGE, 3), np.float32)
    for entry in range(m):
        row, col = divmod(entry, cells)
        block = (slice(None), slice(row * side + 2, (row + 1) * side - 2), slice(col * side + 2, (col + 1) * side - 2))
        images[block] += values[:, entry, None, None, None] * colours[entry % len(colours)]
    images += np.random.default_rng(seed).normal(0, PIXEL_NOISE, images.shape)
    return np.clip(images, 0, 255).astype(np.uint8)


def task_cases(data: Path) -> list[dict]:
    """Our five tasks from pixels and from state: (name, demos, action space, episode index, truth)."""
    cases = []
    for task, setup in TASKS.items():
        arm = "obs_mode" in setup.env_kwargs
        kinds = {"image": {}, "state": {"obs_mode": "state"}} if arm else {"state": {}}
        for kind, kwargs in kinds.items():
            path = data / f"{task}_{kind}.hdf5"
            if not path.exists():
                collect(setup.env_id, setup.demos, seed=0, out=path, env_kwargs=kwargs, progress=False, require_success=True)
            demos, info = load_demonstrations(path)
            truth = {"stochastic": "yes", "independence": "violated"}
            base = {"case": task, "episodes": setup.demos, "truth": truth, "space": info.action_space}
            cases.append({**base, "observation": kind, "demos": demos, "episode_index": info.episode_index()})
            if not arm:  # the car's sensors drawn as an image
                pixels = Demonstrations(blob_images(np.asarray(demos.observations, np.float64), seed=0), demos.actions)
                cases.append({**base, "observation": "image", "demos": pixels, "episode_index": info.episode_index()})
    return cases


def random_cases(count: int, first: int = 0) -> list[dict]:
    """Random categorical joints (seeds first, first + 1, ...) with image observations and their truth."""
    cases = []
    for seed in range(first, first + count):
        problem = random_categorical_joint(seed, num_samples=RANDOM_SAMPLES)
        which = np.argmax(problem.demonstrations.observations, axis=1)
        tables = [problem.distribution(o) for o in problem.probes[np.unique(which)]]
        stochastic = any(len(t) > 1 for t in tables)
        dependent = any(not _is_product(t) for t in tables)
        obs = blob_images(np.asarray(problem.demonstrations.observations, np.float64), seed)
        cases.append({
            "case": problem.name, "observation": "image", "episodes": RANDOM_EPISODES,
            "demos": Demonstrations(obs, problem.demonstrations.actions), "space": problem.action_space,
            "episode_index": np.repeat(np.arange(RANDOM_EPISODES), RANDOM_SAMPLES // RANDOM_EPISODES),
            "truth": {"stochastic": "yes" if stochastic else "no", "independence": "violated" if dependent else "holds"},
        })
    return cases


def _is_product(table: dict[tuple, float], tolerance: float = 1e-9) -> bool:
    """Whether a joint {action: p} equals the product of its marginals everywhere on the product grid."""
    keys = list(table)
    width = len(keys[0])
    marginals = [{} for _ in range(width)]
    for key, p in table.items():
        for i, v in enumerate(key):
            marginals[i][v] = marginals[i].get(v, 0.0) + p
    grid = [[()]]
    for marginal in marginals:
        grid = [[g + (v,) for g in grid[0] for v in marginal]]
    return all(abs(table.get(key, 0.0) - math.prod(marginals[i][v] for i, v in enumerate(key))) <= tolerance for key in grid[0])


def run_case(case: dict) -> dict:
    start = time.perf_counter()
    report = analyze(case["demos"], action_space=case["space"], episode_index=case["episode_index"])
    seconds = time.perf_counter() - start
    answers = {"stochastic": report.stochastic_answer, "independence": report.independence_answer}
    wrong = [key for key, value in answers.items() if value != "cannot tell" and value != case["truth"][key]]
    gap = report.likelihood_gap
    return {
        "case": case["case"], "observation": case["observation"], "episodes": case["episodes"],
        "samples": report.samples, **answers, "truth": case["truth"],
        "result": "wrong" if wrong else ("cannot tell" if "cannot tell" in answers.values() else "correct"),
        "feature_space": report.feature_space, "disagreement": round(report.disagreement, 4),
        "disagreement_interval": [round(v, 4) for v in report.disagreement_interval],
        "gap": None if gap is None else [round(gap.gap, 3), round(gap.low, 3), round(gap.high, 3)],
        "seconds": round(seconds, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("/tmp/doctor-data"), help="Folder for the collected datasets.")
    parser.add_argument("--out", type=Path, default=None, help="Also write the JSON lines here.")
    parser.add_argument("--random", type=int, default=20, help="Random problems to run.")
    parser.add_argument("--first-random", type=int, default=0, help="Seed of the first random problem.")
    parser.add_argument("--skip-tasks", action="store_true", help="Run the random problems only.")
    args = parser.parse_args()
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "2")))
    args.data.mkdir(parents=True, exist_ok=True)
    cases = ([] if args.skip_tasks else task_cases(args.data)) + random_cases(args.random, args.first_random)
    lines = []
    for case in cases:
        line = run_case(case)
        lines.append(line)
        print(json.dumps(line), flush=True)
    if not Path("/tmp/stochact-robotics").exists():
        lines.append({"case": "Fetch", "result": "skipped", "why": "gymnasium_robotics is not installed"})
        print(json.dumps(lines[-1]))
    counts = {r: sum(line["result"] == r for line in lines) for r in ("correct", "cannot tell", "wrong")}
    random_correct = sum(line["result"] == "correct" for line in lines if line["case"].startswith("categorical"))
    summary = {"summary": counts, "random_correct": f"{random_correct}/{args.random}"}
    print(json.dumps(summary))
    if args.out is not None:
        from stochact.outputs import write_text

        write_text(args.out, "".join(json.dumps(line) + "\n" for line in [*lines, summary]))


if __name__ == "__main__":
    main()

"""The dataset doctor (`stochact analyze`) against the truth, from pixels and from state.

Every case's demonstrator knows its action distribution, so the right answers are known. The truth is read off that
distribution at the states the collected demonstrations visited (each episode replayed from its seed, its actions
checked against the stored ones): "stochastic" where some visited state has more than one action, "violated" where
some visited state's joint is not the product of its marginals.

- our five tasks, with the reproduction's demonstration counts (`stochact.experiments.reproduce.TASKS`). The arm
  demonstrators give their exact distribution (`Expert.action_distribution`) at every visited state. The car's
  have continuous actions and no such table: their `sample(n)` draws, at `TRUTH_STATES` visited states, are tested
  against the product of their own marginals (`_product_p_value`: energy distance, permutation test). The arm tasks
  run from the 150 px camera image (with the end-effector position and gripper, the tasks' default observation)
  and from the object state; the car's observation is its 8 line sensors, given as they are and drawn as an image
  (one blob per sensor);
- both Gymnasium-Robotics Fetch tasks (FetchPush, FetchPickAndPlace; `stochact.experts.fetch`) from their state
  observation, with the demonstration count of `benchmarks/bench_external.py` and its default demonstrators. Both
  have continuous actions, so their truth is sampled as the car's;
- 20 random categorical joints and 20 random products of independent marginals (`stochact.data.random_joints`, its
  `independent` option), their one-hot observation drawn as an image (one coloured blob per observation, with
  pixel noise so that no two frames are equal), with their exact tables at the observations drawn.

A "cannot tell" is honest, not wrong; a wrong answer is a confident one that disagrees with the truth. Prints one
JSON line per case and a summary line; `--out` also writes them (docs/results/doctor.jsonl):

    MUJOCO_GL=egl python benchmarks/bench_doctor.py --data /tmp/doctor-data --out docs/results/doctor.jsonl
    MUJOCO_GL=egl /tmp/stochact-robotics/bin/python benchmarks/bench_doctor.py --cases FetchPush FetchPickAndPlace \
        --random 0 --random-product 0 --out docs/results/doctor.jsonl --merge

Fetch needs gymnasium_robotics (the robotics venv, `make robotics-env`); elsewhere it is reported as skipped.
`--merge` keeps the lines of an existing `--out` for the cases not run now.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

from stochact import make_expert
from stochact.analysis.stochasticity import analyze
from stochact.data.collect import collect, run_expert_episode
from stochact.data.demonstrations import Demonstrations
from stochact.data.hdf5 import DatasetInfo, load_demonstrations
from stochact.data.random_joints import random_categorical_joint
from stochact.envs.trust import make_env, module_of
from stochact.experiments.reproduce import TASKS
from stochact.experts.base import Expert
from stochact.outputs import write_text

BLOB_IMAGE = 48
"""Side (px) of the images the blob rendering draws."""
PIXEL_NOISE = 8.0
"""Std of the Gaussian pixel noise (0-255 scale) added to every blob image."""
RANDOM_EPISODES = 15
RANDOM_SAMPLES = 1500
"""Samples of each random problem, dealt into `RANDOM_EPISODES` episodes of consecutive samples."""
FETCH_TASKS = {"FetchPush": "gymnasium_robotics:FetchPush-v4", "FetchPickAndPlace": "gymnasium_robotics:FetchPickAndPlace-v4"}
FETCH_DEMOS = 50
"""Fetch demonstrations per task, from episode seeds 0, 1, ... (`benchmarks/bench_external.py`'s DEMOS)."""
TRUTH_STATES = 60
"""Visited states at which a demonstrator without an exact table is tested against the product of its marginals."""
TRUTH_DRAWS = 128
"""Joint draws per tested state, and as many more whose columns are shuffled apart (draws from the product)."""
TRUTH_PERMUTATIONS = 199
TRUTH_LEVEL = 0.01
"""Per-state significance level; the joint is "violated" when more states reject than chance explains (p < 1e-3)."""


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


class _Witness(Expert):
    """The demonstrator `inner`, noting before each action its distribution in the state it acts in: its exact table
    where it has one, else `2 * TRUTH_DRAWS` draws of `inner.sample`, made on a generator of the witness's own so that
    the demonstration stays the one `collect` recorded."""

    def __init__(self, inner: Expert, notes: list, seed: int | None):
        super().__init__(inner.env, seed)
        self.inner, self.notes = inner, notes
        self.exact = type(inner).action_distribution is not Expert.action_distribution

    @property
    def mode(self) -> str | None:
        return self.inner.mode

    def reset(self) -> None:
        self.inner.reset()

    def act(self) -> np.ndarray:
        if self.exact:
            self.notes.append(self.inner.action_distribution())
        else:
            own, self.inner.np_random = self.inner.np_random, self.np_random
            try:
                self.notes.append(np.asarray(self.inner.sample(2 * TRUTH_DRAWS), np.float64))
            finally:
                self.inner.np_random = own
        return self.inner.act()


def visited_truth(env_id: str, env_kwargs: dict, info: DatasetInfo, actions: np.ndarray, seed: int = 0) -> dict:
    """The truth at the states the dataset's episodes visited: each replayed from its seed with a `_Witness`, its
    actions checked against the stored ones."""
    env = make_env(env_id, env_kwargs, trusted_modules=[module_of(env_id) or ""])
    notes: list = []

    def witness(e, s: int | None) -> _Witness:
        return _Witness(make_expert(e, s), notes, None if s is None else s + 1)  # a stream apart from the demonstrator's

    try:
        for episode in info.episodes:
            _, replayed, *_ = run_expert_episode(env, episode.seed, witness)
            stored = actions[episode.start:episode.start + episode.length]
            if replayed.shape != stored.shape or not np.array_equal(replayed, stored):
                raise ValueError(f"{env_id} episode {episode.name} (seed {episode.seed}) replays differently from the file")
    finally:
        env.close()
    return truth_from_notes(notes, np.random.default_rng(seed))


def truth_from_notes(notes: list, rng: np.random.Generator) -> dict:
    """Truth from per-state notes: exact {action: p} tables, or (2n, D) draws tested at `TRUTH_STATES` of them."""
    if isinstance(notes[0], dict):
        stochastic = [sum(p > 0 for p in t.values()) > 1 for t in notes]
        dependent = [not _is_product(t) for t in notes]
        violated = any(dependent)
        source = f"exact distribution at {len(notes)} visited states"
    else:
        tested = rng.choice(len(notes), size=min(TRUTH_STATES, len(notes)), replace=False)
        stochastic = [bool((draws.std(axis=0) > 1e-6).any()) for draws in notes]
        dependent = [_product_p_value(notes[i], rng) <= TRUTH_LEVEL for i in tested]
        violated = _binomial_tail(sum(dependent), len(dependent), TRUTH_LEVEL) < 1e-3  # more rejections than chance
        source = (f"{2 * TRUTH_DRAWS} draws per state (no exact distribution), tested against the product of their "
                  f"marginals at {len(tested)} of {len(notes)} visited states")
    return {
        "stochastic": "yes" if any(stochastic) else "no", "independence": "violated" if violated else "holds",
        "stochastic_share": round(float(np.mean(stochastic)), 4), "dependent_share": round(float(np.mean(dependent)), 4),
        "source": source,
    }


def _product_p_value(draws: np.ndarray, rng: np.random.Generator) -> float:
    """Permutation p-value of "the joint is the product of its marginals" at one state, from (2n, D) joint draws: the
    first n against the last n with each column shuffled on its own, by their energy distance (Szekely & Rizzo)."""
    n = len(draws) // 2
    pooled = np.concatenate([draws[:n], rng.permuted(draws[n:2 * n], axis=0)])  # (2n, D)
    spread = pooled.std(axis=0)
    pooled = pooled / np.where(spread > 0, spread, 1.0)
    distance = np.linalg.norm(pooled[:, None] - pooled[None], axis=-1)  # (2n, 2n)

    def energy(first: np.ndarray) -> float:
        a, b = first, ~first
        return 2 * distance[np.ix_(a, b)].mean() - distance[np.ix_(a, a)].mean() - distance[np.ix_(b, b)].mean()

    observed = energy(np.arange(2 * n) < n)
    null = [energy(rng.permutation(2 * n) < n) for _ in range(TRUTH_PERMUTATIONS)]
    return (1 + sum(v >= observed for v in null)) / (TRUTH_PERMUTATIONS + 1)


def _binomial_tail(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p)."""
    return sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k, n + 1))


def _dataset_case(name: str, env_id: str, episodes: int, kwargs: dict, path: Path, replay_kwargs: dict,
                  require_success: bool) -> tuple[dict, Demonstrations]:
    """Collect (once) and load a task's dataset; its truth is replayed once and kept beside it."""
    if not path.exists():
        collect(env_id, episodes, seed=0, out=path, env_kwargs=kwargs, progress=False, require_success=require_success)
    demos, info = load_demonstrations(path)
    truth_path = path.with_suffix(".truth.json")
    if truth_path.exists():
        truth = json.loads(truth_path.read_text())
    else:
        truth = visited_truth(env_id, replay_kwargs, info, np.asarray(demos.actions))
        write_text(truth_path, json.dumps(truth) + "\n")
    base = {"case": name, "episodes": episodes, "truth": truth, "space": info.action_space, "episode_index": info.episode_index()}
    return base, demos


def task_cases(data: Path, names: set[str] | None = None) -> list[dict]:
    """Our five tasks from pixels and from state, and the Fetch tasks from state (where gymnasium_robotics is
    installed): (name, demos, action space, episode index, truth). `names` picks some."""
    cases = []
    for task, setup in TASKS.items():
        if names is not None and task not in names:
            continue
        arm = "obs_mode" in setup.env_kwargs
        kinds = {"image": {}, "state": {"obs_mode": "state"}} if arm else {"state": {}}
        for kind, kwargs in kinds.items():
            # The arm demonstrators read the simulator, not the camera: the replay for the truth skips the rendering.
            replay = {"obs_mode": "state"} if arm else kwargs
            base, demos = _dataset_case(task, setup.env_id, setup.demos, kwargs, data / f"{task}_{kind}.hdf5", replay, True)
            cases.append({**base, "observation": kind, "demos": demos})
            if not arm:  # the car's sensors drawn as an image
                pixels = Demonstrations(blob_images(np.asarray(demos.observations, np.float64), seed=0), demos.actions)
                cases.append({**base, "observation": "image", "demos": pixels})
    for task, env_id in FETCH_TASKS.items():
        if (names is None or task in names) and importlib.util.find_spec("gymnasium_robotics") is not None:
            base, demos = _dataset_case(task, env_id, FETCH_DEMOS, {}, data / f"{task}_state.hdf5", {}, False)
            cases.append({**base, "observation": "state", "demos": demos})
    return cases


def random_cases(count: int, first: int = 0, independent: bool = False) -> list[dict]:
    """Random categorical joints (seeds first, first + 1, ...; products of independent marginals with `independent`)
    with image observations and their truth, from their exact tables at the observations drawn."""
    cases = []
    for seed in range(first, first + count):
        problem = random_categorical_joint(seed, num_samples=RANDOM_SAMPLES, independent=independent)
        which = np.argmax(problem.demonstrations.observations, axis=1)
        truth = truth_from_notes([problem.distribution(problem.probes[o]) for o in which], np.random.default_rng(seed))
        obs = blob_images(np.asarray(problem.demonstrations.observations, np.float64), seed)
        cases.append({
            "case": problem.name, "observation": "image", "episodes": RANDOM_EPISODES,
            "demos": Demonstrations(obs, problem.demonstrations.actions), "space": problem.action_space,
            "episode_index": np.repeat(np.arange(RANDOM_EPISODES), RANDOM_SAMPLES // RANDOM_EPISODES),
            "truth": {**truth, "source": "exact distribution at the observations drawn"},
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


def summary(lines: list[dict]) -> dict:
    """Counts of each result, over everything and over each kind of random problem."""
    counts = {r: sum(line["result"] == r for line in lines) for r in ("correct", "cannot tell", "wrong")}
    out: dict = {"summary": counts}
    for kind in ("joint", "product"):
        mine = [line for line in lines if line["case"].startswith(f"categorical_{kind}_")]
        if mine:
            good = sum(line["result"] == "correct" for line in mine)
            told = sum(line["result"] == "cannot tell" for line in mine)
            out[f"random_{kind}"] = f"{good}/{len(mine)} correct, {told} cannot tell"
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("/tmp/doctor-data"), help="Folder for the collected datasets.")
    parser.add_argument("--out", type=Path, default=None, help="Also write the JSON lines here.")
    parser.add_argument("--merge", action="store_true", help="Keep --out's lines for the cases not run now.")
    parser.add_argument("--cases", nargs="*", default=None, help="Task cases to run (default: all; none: no task).")
    parser.add_argument("--random", type=int, default=20, help="Random dependent problems to run.")
    parser.add_argument("--random-product", type=int, default=20, help="Random independent problems to run.")
    parser.add_argument("--first-random", type=int, default=0, help="Seed of the first random problem.")
    args = parser.parse_args()
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "2")))
    args.data.mkdir(parents=True, exist_ok=True)
    names = None if args.cases is None else set(args.cases)
    lines = []

    def emit(line: dict) -> None:
        lines.append(line)
        print(json.dumps(line), flush=True)

    for case in task_cases(args.data, names):
        emit(run_case(case))
    if importlib.util.find_spec("gymnasium_robotics") is None and (names is None or names & set(FETCH_TASKS)):
        emit({"case": "Fetch", "result": "skipped", "why": "gymnasium_robotics is not installed (make robotics-env)"})
    for case in random_cases(args.random, args.first_random) + random_cases(args.random_product, args.first_random, True):
        emit(run_case(case))
    if args.merge and args.out is not None and args.out.exists():
        now = {(line["case"], line.get("observation")) for line in lines}
        kept = [json.loads(text) for text in args.out.read_text().splitlines() if text.strip()]
        lines = [line for line in kept if "summary" not in line and (line["case"], line.get("observation")) not in now
                 and not (line["case"] == "Fetch" and any(c in FETCH_TASKS for c, _ in now))] + lines
    total = summary(lines)
    print(json.dumps(total))
    if args.out is not None:
        write_text(args.out, "".join(json.dumps(line) + "\n" for line in [*lines, total]))


if __name__ == "__main__":
    main()

"""The paper's experiments in one command: demonstrations -> each method x seed -> evaluation -> report.

For every task it collects the paper's number of demonstrations (10 for the car, 15 for the arm) with a fresh
set of episode seeds per training seed, trains each method, evaluates it on held-out episode seeds, and writes a
report folder laid out like the paper's tables, with our 95% intervals beside the paper's figures. Finished cells
are kept on disk (`cells/<task>/<method>/seed<k>/`) with the configuration that produced them, so a rerun with the
same configuration resumes instead of recomputing; a cell interrupted mid-training continues from its last
training checkpoint (`cells/.../training/`, see `stochact.training.checkpoint`), one killed during evaluation keeps its
trained policy.

The arm tasks run in `obs_mode="state"` by default (object poses instead of the camera image). `--arm-obs image`
runs them from pixels, each task at its own image size (`TaskSetup.image_size`: 64x64 for Reach and PushPen, the
paper's 150x150 for PickPlace; `--arm-image-size` sets one size for all) with random-shift augmentation, and hand
back the moving average of their weights (`ReproduceConfig.image_ema_decay`): docs/results/image/ has the run and its
wall time on two CPU cores.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import multiprocessing
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from stochact.config import RUN_FILE, DataConfig, RunConfig, run_document, task_record
from stochact.training.config import DEFAULT_BATCH_SIZE, TrainingConfig
from stochact.model.config import policy_config
from stochact.model.policy import build_policy
from stochact.outputs import write_text
from stochact.training.averaging import check_decay
from stochact.training.checkpoint import DEFAULT_CHECKPOINT_EVERY, LAST, saved_step

PaperMetric = Literal["success", "time"]


@dataclass(frozen=True)
class TaskSetup:
    """How the reproduction runs one task, and what the paper measured on it."""

    env_id: str
    demos: int
    """Demonstrations per training run (the paper's numbers)."""
    metric: PaperMetric
    """The paper's figure: success rate, or mean completion time (s) for line following."""
    paper: dict[str, float]
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    """Overrides for `make_policy` (the car uses the paper's FC128-ReLU-FC16 encoder and GMM-4 heads)."""
    method_policy_kwargs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Further overrides for one method, on top of `policy_kwargs`."""
    action_names: tuple[str, ...] = ()
    """Labels of the action dimensions in the histograms."""
    image_size: int = 64
    """Camera image side (px) of the arm runs from pixels (`arm_obs="image"`) unless `arm_image_size` sets one size
    for every task."""
    image_shift: float = 0.0
    """Random-shift augmentation of the runs from pixels, as a share of the image side (0: none)."""
    steps: int = 3000
    """Adam steps (batch 64). The car gets 5000: with an all-zero observation on DriveStraight the head must hit the
    matched-motor curve to ~0.003 PWM, and 3000 steps left some seeds off it. The arm keeps 3000: with 15
    demonstrations longer training overfits and some PickPlace seeds collapse. Both uniform runs are in
    docs/results/README.md ("How the training budget was chosen")."""


CAR_NETWORK = {"trunk_sizes": (128,), "feature_dim": 16, "continuous": "values"}
"""The paper's car network (FC128-ReLU-FC16), and its Gaussian mixtures over the PWM values (not bins)."""
CAR_METHODS = {"joint": {"continuous": "bins"}}
"""The joint head's one categorical over every action needs the PWM values binned (32 x 32 joint values)."""
CAR_ACTIONS = ("left PWM", "right PWM")
ARM_ACTIONS = ("x move", "y move", "z move", "gripper")
ARM_IMAGE_SHIFT = 8 / 150
"""Random shift of every arm task from pixels, as a share of the image side (8 px at 150, 3 px at 64). Without it
the image policies can fit the 15 demonstrations' layouts one by one: on Reach the independent head's mixed
actions then rarely met a block and the variational latent did not carry the choice of route
(docs/results/image/README.md)."""
TASKS: dict[str, TaskSetup] = {
    "DriveStraight": TaskSetup(
        "stochact/DriveStraight-v0", 10, "success",
        {"independent": 0.60, "autoregressive": 0.90, "gan": 0.70, "variational": 0.90}, policy_kwargs=CAR_NETWORK,
        method_policy_kwargs=CAR_METHODS, action_names=CAR_ACTIONS, steps=5000,
    ),
    "LineFollow": TaskSetup(
        "stochact/LineFollow-v0", 10, "time",
        {"independent": 90.28, "autoregressive": 70.28, "gan": 85.1, "variational": 66.9}, policy_kwargs=CAR_NETWORK,
        method_policy_kwargs=CAR_METHODS, action_names=CAR_ACTIONS, steps=5000,
    ),
    "Reach": TaskSetup(
        "stochact/Reach-v0", 15, "success",
        {"independent": 0.60, "autoregressive": 1.0, "gan": 1.0, "variational": 1.0}, {"obs_mode": "state"},
        action_names=ARM_ACTIONS, image_shift=ARM_IMAGE_SHIFT,
    ),
    "PushPen": TaskSetup(
        "stochact/PushPen-v0", 15, "success",
        {"independent": 0.266, "autoregressive": 1.0, "gan": 0.0, "variational": 1.0}, {"obs_mode": "state"},
        action_names=ARM_ACTIONS, image_shift=ARM_IMAGE_SHIFT,
    ),
    "PickPlace": TaskSetup(
        "stochact/PickPlace-v0", 15, "success",
        {"independent": 0.20, "autoregressive": 1.0, "gan": 0.0, "variational": 1.0}, {"obs_mode": "state"},
        action_names=ARM_ACTIONS, image_size=150, image_shift=ARM_IMAGE_SHIFT,
    ),
}


@dataclass
class ReproduceConfig:
    """One reproduction run. `quick` replaces the budgets by small ones: a check of the whole pipeline in minutes."""

    tasks: tuple[str, ...] = tuple(TASKS)
    methods: tuple[str, ...] = ("independent", "autoregressive", "gan", "variational")
    seeds: int = 3
    """Training seeds per (task, method); each also draws its own demonstrations."""
    episodes: int = 50
    """Evaluation episodes per seed."""
    steps: int | None = None
    """Adam steps per training run (batch 64); None = each task's own budget (`TaskSetup.steps`)."""
    quick: bool = False
    out: Path = Path("runs/reproduce")
    workers: int = 0
    """Cells run in parallel processes; 0 = one per CPU core, 1 = in this process."""
    arm_obs: Literal["state", "image"] = "state"
    arm_image_size: int | None = None
    """Camera image side (px) of every arm task with `arm_obs="image"`; None = each task's own
    (`TaskSetup.image_size`): 64 for Reach and PushPen, which keeps the ordering of the methods at a fraction of the
    paper's 150 px training cost, and 150 for PickPlace, whose cuboid and hollow move by 1 cm (1.9 px at 64)
    between episodes, too little for a 64 px policy to place it (docs/results/README.md, "From pixels")."""
    image_ema_decay: float | None = 0.995
    """The runs from pixels hand back the moving average of their weights with this decay (`stochact.training.averaging`);
    None: the last step's weights. With the last step's weights the image policies' success swung widely between
    training seeds (docs/results/image/README.md measures both)."""
    fidelity: bool = True
    """Measure the joint distance to the demonstrator on visited states (skipped in quick mode)."""
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY
    """Steps between a cell's training checkpoints (where an interrupted cell resumes); not part of a cell's key."""

    def __post_init__(self) -> None:
        from stochact import methods

        unknown = [t for t in self.tasks if t not in TASKS]
        if unknown:
            raise ValueError(f"unknown task(s) {unknown}; known tasks: {', '.join(TASKS)}")
        unknown = [m for m in self.methods if m not in methods()]
        if unknown:
            raise ValueError(f"unknown method(s) {unknown}; known methods: {', '.join(methods())}")
        if not self.tasks or not self.methods:
            raise ValueError("need at least one task and one method")
        if self.seeds < 1 or self.episodes < 1 or (self.steps is not None and self.steps < 1) or self.workers < 0:
            raise ValueError(
                f"need seeds, episodes, steps >= 1 and workers >= 0; got {self.seeds}, {self.episodes}, {self.steps}, {self.workers}"
            )
        if self.image_ema_decay is not None:
            check_decay(self.image_ema_decay, "image_ema_decay")
        if self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every must be >= 1 steps, got {self.checkpoint_every}")
        if self.arm_obs not in ("state", "image"):
            raise ValueError(f"arm_obs must be 'state' or 'image', got {self.arm_obs!r}")
        if self.arm_image_size is not None and not 16 <= self.arm_image_size <= 640:
            raise ValueError(f"arm_image_size must be in [16, 640] pixels, got {self.arm_image_size}")
        if self.quick:
            self.seeds, self.episodes, self.steps, self.fidelity = 1, min(self.episodes, 20), min(self.steps or 1000, 1000), False
        self.out = Path(self.out)


@dataclass(frozen=True)
class Cell:
    """One (task, method, seed) training and evaluation run; `key` is what makes a stored result reusable."""

    task: str
    method: str
    seed: int
    env_id: str
    env_kwargs: dict[str, Any]
    policy_kwargs: dict[str, Any]
    demos: int
    steps: int
    episodes: int
    fidelity: bool
    ema_decay: float | None = None
    """Decay of the weight average training hands back (`stochact.train`'s `ema_decay`); None: the last step's."""

    @property
    def name(self) -> str:
        return f"{self.task}/{self.method}/seed{self.seed}"

    @property
    def demo_seed(self) -> int:
        """First episode seed of this seed's demonstrations; evaluation uses `eval_seed`, far from any of them."""
        return 1000 * (self.seed + 1)

    @property
    def eval_seed(self) -> int:
        return 100_000 + 1000 * self.seed

    def run_config(self, dataset: Path) -> RunConfig:
        """This cell as the run config `stochact train` takes: `stochact train --config` on the cell's run.json
        trains the same policy."""
        return RunConfig(
            data=DataConfig(path=Path(dataset).resolve()),
            policy=policy_config(self.method, **self.policy_kwargs),
            training=TrainingConfig(steps=self.steps, seed=self.seed, ema_decay=self.ema_decay, batch_size=DEFAULT_BATCH_SIZE),
        )

    def key(self) -> dict[str, Any]:
        from stochact import __version__

        return {**dataclasses.asdict(self), "stochact_version": __version__}


def from_pixels(config: ReproduceConfig, setup: TaskSetup) -> bool:
    return config.arm_obs == "image" and "obs_mode" in setup.env_kwargs


def image_size(config: ReproduceConfig, setup: TaskSetup) -> int:
    return config.arm_image_size if config.arm_image_size is not None else setup.image_size


def task_env_kwargs(config: ReproduceConfig, setup: TaskSetup) -> dict[str, Any]:
    if from_pixels(config, setup):
        return {**setup.env_kwargs, "obs_mode": "image", "image_size": image_size(config, setup)}
    return dict(setup.env_kwargs)


def task_policy_kwargs(config: ReproduceConfig, setup: TaskSetup, method: str) -> dict[str, Any]:
    kwargs = {**setup.policy_kwargs, **setup.method_policy_kwargs.get(method, {})}
    shift = round(setup.image_shift * image_size(config, setup)) if from_pixels(config, setup) else 0
    return {**kwargs, "random_shift": shift} if shift else kwargs


def plan(config: ReproduceConfig) -> list[Cell]:
    return [
        Cell(
            task, method, seed, TASKS[task].env_id, task_env_kwargs(config, TASKS[task]),
            task_policy_kwargs(config, TASKS[task], method),
            TASKS[task].demos, config.steps or TASKS[task].steps, config.episodes, config.fidelity,
            config.image_ema_decay if from_pixels(config, TASKS[task]) else None,
        )
        for task in config.tasks
        for method in config.methods
        for seed in range(config.seeds)
    ]


def check_supported(cells: list[Cell]) -> None:
    """Raise ValueError naming the task and method if a method cannot take a task's spaces, before any cell runs."""
    import gymnasium as gym

    import stochact

    checked: set[str] = set()
    for cell in cells:
        key = json.dumps([cell.env_id, cell.env_kwargs, cell.method, cell.policy_kwargs], sort_keys=True)
        if key in checked:
            continue
        checked.add(key)
        env = gym.make(cell.env_id, **cell.env_kwargs)
        try:
            stochact.make_policy(cell.method, env.observation_space, env.action_space, **cell.policy_kwargs)
        except ValueError as error:
            raise ValueError(f"{cell.task}/{cell.method}: {error}") from None
        finally:
            env.close()


def _json(value: Any) -> Any:
    """JSON-normalised copy (tuples -> lists), so stored keys compare equal to fresh ones."""
    return json.loads(json.dumps(value))


def dataset_path(out: Path, cell: Cell) -> Path:
    return out / "data" / f"{cell.task}-seed{cell.seed}.hdf5"


def ensure_dataset(out: Path, cell: Cell) -> Path:
    """Collect this seed's demonstrations unless the same ones are already on disk."""
    from stochact.data.collect import collect

    path = dataset_path(out, cell)
    key = {"env_id": cell.env_id, "env_kwargs": cell.env_kwargs, "demos": cell.demos, "seed": cell.demo_seed}
    key_path = path.with_suffix(".json")
    if path.is_file() and key_path.is_file() and json.loads(key_path.read_text()) == _json(key):
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    collect(cell.env_id, cell.demos, seed=cell.demo_seed, out=path, env_kwargs=cell.env_kwargs, progress=False, require_success=True)
    write_text(key_path, json.dumps(key, indent=2))
    return path


def cell_dir(out: Path, cell: Cell) -> Path:
    return out / "cells" / cell.task / cell.method / f"seed{cell.seed}"


def finished(out: Path, cell: Cell) -> bool:
    directory = cell_dir(out, cell)
    key_path, eval_path = directory / "cell.json", directory / "eval.json"
    return key_path.is_file() and eval_path.is_file() and json.loads(key_path.read_text()) == _json(cell.key())


def training_dir(out: Path, cell: Cell) -> Path:
    """The cell's training checkpoints, with the cell.json of the configuration that started them."""
    return cell_dir(out, cell) / "training"


def trained_steps(out: Path, cell: Cell) -> int | None:
    """Steps of this cell's configuration already trained and checkpointed; None if none are."""
    started = training_dir(out, cell) / "cell.json"
    if not started.is_file() or json.loads(started.read_text()) != _json(cell.key()):
        return None
    return saved_step(training_dir(out, cell))


def run_cell(out: Path, cell: Cell, dataset: Path, checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY) -> dict[str, Any]:
    """Train (or resume training) and evaluate one cell; writes training/, policy/, metrics.jsonl, eval.json and
    cell.json (last, as the marker). `train_seconds` counts this call's training only."""
    import torch

    import stochact
    from stochact.data.hdf5 import load_demonstrations
    from stochact.evaluation.evaluate import FidelityConfig, demonstration_mode_counts, evaluate

    torch.set_num_threads(1)
    directory, training = cell_dir(out, cell), training_dir(out, cell)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "cell.json").unlink(missing_ok=True)
    done = trained_steps(out, cell)
    if done is None:
        training.mkdir(exist_ok=True)
        write_text(training / "cell.json", json.dumps(cell.key(), indent=2))
    start = time.perf_counter()
    demos, info = load_demonstrations(dataset)
    run = cell.run_config(dataset)
    run = dataclasses.replace(run, training=dataclasses.replace(run.training, checkpoint_every=checkpoint_every))
    if done == cell.steps:
        policy = stochact.load_policy(training / LAST)
    else:
        policy = build_policy(run.policy, info.observation_space, info.action_space, run.training.seed, demos.actions)
        stochact.train(
            policy, demos, **run.training.train_options(),
            log_path=directory / "metrics.jsonl", progress=False, checkpoint_dir=training, resume=done is not None,
            episode_index=info.episode_index(),
        )
    train_s = time.perf_counter() - start
    policy.save(directory / "policy")
    run = dataclasses.replace(run, policy=policy.config)
    write_text(directory / RUN_FILE, run_document(run, task_record(info, dataset, len(demos))))
    result = evaluate(
        policy, cell.env_id, cell.env_kwargs, episodes=cell.episodes, seed=cell.eval_seed, num_envs=1,
        fidelity=FidelityConfig() if cell.fidelity else None,
        demonstration_modes=demonstration_mode_counts(episode.mode for episode in info.episodes),
    )
    record = {**result.to_dict(), "train_seconds": train_s, "seconds": time.perf_counter() - start, "samples": len(demos)}
    write_text(directory / "eval.json", json.dumps(record, indent=2))
    write_text(directory / "cell.json", json.dumps(cell.key(), indent=2))
    return record


def load_cell(out: Path, cell: Cell) -> dict[str, Any]:
    return json.loads((cell_dir(out, cell) / "eval.json").read_text())


def _format_duration(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes}m{secs:02d}s"


def run(config: ReproduceConfig, log=print) -> dict[str, Any]:
    """Run (or resume) every cell, then write the report; returns the results dict saved as results.json."""
    from stochact.analysis.stochasticity import analyze
    from stochact.data.hdf5 import load_demonstrations
    from stochact.experiments.report import write_report

    from stochact.cli import _writable_dir

    out = _writable_dir(config.out)
    cells = plan(config)
    check_supported(cells)
    start = time.perf_counter()
    todo = [c for c in cells if not finished(out, c)]
    log(f"{len(cells)} cells ({len(cells) - len(todo)} already finished in {out}), {len(todo)} to run")

    datasets = {(c.task, c.seed): ensure_dataset(out, c) for c in cells}
    analyses = {}
    for task in config.tasks:
        demos, info = load_demonstrations(datasets[(task, 0)])
        report = analyze(
            demos, out / "analysis" / task, action_space=info.action_space, episode_index=info.episode_index(),
            action_names=list(TASKS[task].action_names) or None,
        )
        analyses[task] = report.to_dict()

    workers = config.workers or os.cpu_count() or 1
    durations: list[float] = []

    def progress(done_cell: Cell, record: dict[str, Any]) -> None:
        durations.append(record["seconds"])
        left = len(todo) - len(durations)
        eta = np.mean(durations) * left / min(workers, max(left, 1)) if left else 0.0
        log(
            f"[{len(durations)}/{len(todo)}] {done_cell.name}: success {record['success_rate']:.0%} "
            f"({record['seconds']:.0f} s) | elapsed {_format_duration(time.perf_counter() - start)}, ETA {_format_duration(eta)}"
        )

    for cell in todo:
        if (done := trained_steps(out, cell)) is not None:
            log(f"{cell.name}: resuming from its training checkpoint at step {done} of {cell.steps}")
    if workers == 1 or len(todo) <= 1:
        for cell in todo:
            log(f"running {cell.name}")
            progress(cell, run_cell(out, cell, datasets[(cell.task, cell.seed)], config.checkpoint_every))
    else:
        context = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
            futures = {pool.submit(run_cell, out, c, datasets[(c.task, c.seed)], config.checkpoint_every): c for c in todo}
            log(f"running {len(todo)} cells on {workers} processes")
            for future in concurrent.futures.as_completed(futures):
                progress(futures[future], future.result())

    results = {
        "config": _json({k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(config).items()}),
        "seconds": time.perf_counter() - start,
        "cells": [{"cell": _json(c.key()), "result": load_cell(out, c)} for c in cells],
        "analysis": analyses,
    }
    summary = write_report(out, results, TASKS)
    log(summary)
    return results


def register(app) -> None:
    """Add `stochact reproduce` to the CLI."""
    import typer

    @app.command()
    def reproduce(
        tasks: str = typer.Option(",".join(TASKS), help="Comma-separated tasks: " + ", ".join(TASKS)),
        methods: str = typer.Option("independent,autoregressive,gan,variational", help="Comma-separated methods."),
        seeds: int = typer.Option(3, min=1, help="Training seeds per task and method."),
        episodes: int = typer.Option(50, min=1, help="Evaluation episodes per seed."),
        steps: int | None = typer.Option(
            None, min=1, help="Training steps per run (default: 5000 for the car tasks, 3000 for the arm tasks)."
        ),
        quick: bool = typer.Option(False, "--quick", help="1 seed, 20 episodes, 1000 steps, no fidelity pass."),
        out: Path = typer.Option(Path("runs/reproduce"), help="Report folder (resumes finished cells)."),
        workers: int = typer.Option(0, min=0, help="Parallel processes; 0 = one per CPU core."),
        arm_obs: str = typer.Option("state", help="Arm observations: state (object poses) or image (camera)."),
        arm_image_size: int | None = typer.Option(
            None, help="Camera image side in pixels of every arm task with --arm-obs image (default: each task's own, "
            "64 for Reach and PushPen, 150 for PickPlace; the paper's: 150)."
        ),
    ) -> None:
        """Reproduce the paper's tables: collect, train every method with every seed, evaluate, report."""
        from stochact.cli_errors import one_line_errors

        with one_line_errors():
            config = ReproduceConfig(
                tuple(t.strip() for t in tasks.split(",") if t.strip()),
                tuple(m.strip() for m in methods.split(",") if m.strip()),
                seeds, episodes, steps, quick, out, workers, arm_obs, arm_image_size,  # type: ignore[arg-type]
            )
            run(config, log=typer.echo)

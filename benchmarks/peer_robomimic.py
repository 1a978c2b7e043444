"""robomimic's own BC policies (MLP, GMM, VAE) on the reproduction's demonstrations, beside stochact's heads.

    /tmp/robomimic-venv/bin/python benchmarks/peer_robomimic.py --out runs/peers        # our five tasks
    /tmp/robomimic-robotics/bin/python benchmarks/peer_robomimic.py --tasks fetch --out runs/peers   # Fetch
    python benchmarks/peer_robomimic.py --out runs/peers --markdown docs/results/peers.md   # the table

Needs robomimic 0.3.0 (docs/peers.md: how to install it; this script installs nothing). Each cell trains one
robomimic variant through robomimic's config (`config_factory("bc")`), dataset (`SequenceDataset` via
`train_utils.load_data_for_training`, reading our HDF5 file as written) and training loop (`algo_factory` +
`train_utils.run_epoch`, as robomimic's `scripts/train.py` does), with the gradient steps and batch size of our
heads, then rolls the trained `RolloutPolicy` out with `stochact.evaluation.evaluate` on the same episode seeds and the same
success judgement as our heads. Our five tasks use the reproduction's demonstrations (`stochact.experiments.reproduce`: the
same seeds, counts and collection); the Fetch tasks those of `benchmarks/bench_external.py`.

robomimic's policies squash actions into [-1, 1] (tanh). A MultiDiscrete dimension with n categories is given to
robomimic as 2 * index / (n - 1) - 1, and the policy's output is rounded back to the nearest index; Box actions
are trained on as stored and clipped to the action space's bounds at execution.

Prints one JSON line per cell (also appended to OUT/cells.jsonl, so an interrupted grid resumes) and one per
(task, variant) pooled over seeds with its 95% Wilson interval.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

VARIANTS: dict[str, dict[str, Any]] = {
    "bc": {},
    "bc_gmm": {"gmm.enabled": True},
    "bc_vae": {"vae.enabled": True},
    "bc_vae_categorical": {"vae.enabled": True, "vae.prior.use_categorical": True},
}
"""robomimic's `bc` algorithm and its stochastic policies, each with robomimic's defaults for everything else."""
LEARNING_RATE_CHECK: dict[str, dict[str, Any]] = {
    "bc_gmm_lr1e-3": {"gmm.enabled": True, "optim_params.policy.learning_rate.initial": 1e-3},
}
"""Not robomimic's default: its GMM at our heads' learning rate (its 1e-4 is tuned for 200k steps, not 3000)."""
CONFIGS = {**VARIANTS, **LEARNING_RATE_CHECK}

STEPS_PER_EPOCH = 100
"""robomimic's default `experiment.epoch_every_n_steps`; epochs = our gradient steps / this."""
BATCH_SIZE = 64
"""Our heads' batch size (robomimic's default is 100)."""
LATENCY_CALLS = 200
FIRST_TASKS = ("Reach", "PushPen", "PickPlace", "DriveStraight")
"""Tasks where the paper's independent baseline fails: run first."""


@dataclasses.dataclass(frozen=True)
class PeerCell:
    """One (task, variant, seed) run: where its demonstrations come from and how it is evaluated."""

    task: str
    variant: str
    seed: int
    env_id: str
    env_kwargs: dict[str, Any]
    steps: int
    episodes: int
    eval_seed: int

    @property
    def name(self) -> str:
        return f"{self.task}/{self.variant}/seed{self.seed}"


# ----------------------------------------------------------------------------------------------- robomimic side
def config_value(config, path: str) -> Any:
    """The value at a dotted path of a robomimic config ("train.batch_size")."""
    node = config
    for name in path.split("."):
        node = node[name]
    return node


def set_config_value(config, path: str, value: Any) -> None:
    """Set a dotted path of a robomimic config (inside `values_unlocked()`)."""
    *parents, leaf = path.split(".")
    node = config
    for name in parents:
        node = node[name]
    node[leaf] = value


def robomimic_config(variant: str, dataset: Path, obs_keys: list[str], steps: int, seed: int, out: Path):
    """robomimic's `bc` config with `variant`'s policy switched on and our budget; nothing else changed."""
    from robomimic.config import config_factory

    if steps % STEPS_PER_EPOCH:
        raise ValueError(f"steps must be a multiple of {STEPS_PER_EPOCH} (robomimic trains in epochs), got {steps}")
    config = config_factory("bc")
    with config.values_unlocked():
        for path, value in CONFIGS[variant].items():
            set_config_value(config.algo, path, value)
        config.train.data = str(dataset)
        config.train.output_dir = str(out)
        config.train.batch_size = BATCH_SIZE
        config.train.num_epochs = steps // STEPS_PER_EPOCH
        config.experiment.epoch_every_n_steps = STEPS_PER_EPOCH
        config.train.seed = seed
        config.train.cuda = False
        config.experiment.rollout.enabled = False  # our evaluation rolls out, not robomimic's env wrappers
        config.experiment.logging.log_tb = False
        config.observation.modalities.obs.low_dim = list(obs_keys)
        config.observation.modalities.obs.rgb = []
    return config


class UnitActions:
    """robomimic's dataset with each MultiDiscrete index mapped onto [-1, 1], the range its policies squash into."""

    def __init__(self, dataset, nvec: np.ndarray):
        self.dataset, self.nvec = dataset, nvec

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict[str, Any]:
        item = self.dataset[index]
        return {**item, "actions": (2 * item["actions"] / (self.nvec - 1) - 1).astype(np.float32)}


def build_robomimic(config, action_space):
    """Seeding, model and data loader as robomimic's scripts/train.py sets them up; returns (model, loader, shape_meta)."""
    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    import robomimic.utils.train_utils as TrainUtils
    import torch
    from gymnasium import spaces
    from robomimic.algo import algo_factory
    from torch.utils.data import DataLoader

    np.random.seed(config.train.seed)
    torch.manual_seed(config.train.seed)
    ObsUtils.initialize_obs_utils_with_config(config)
    shape_meta = FileUtils.get_shape_metadata_from_dataset(config.train.data, all_obs_keys=config.all_obs_keys)
    model = algo_factory(
        config.algo_name, config, obs_key_shapes=shape_meta["all_shapes"], ac_dim=shape_meta["ac_dim"],
        device=torch.device("cpu"),
    )
    trainset, _ = TrainUtils.load_data_for_training(config, obs_keys=shape_meta["all_obs_keys"])
    if isinstance(action_space, spaces.MultiDiscrete):
        trainset = UnitActions(trainset, action_space.nvec.astype(np.float32))
    loader = DataLoader(trainset, batch_size=config.train.batch_size, shuffle=True, num_workers=0, drop_last=True)
    return model, loader, shape_meta


def train_robomimic(variant: str, dataset: Path, obs_keys: list[str], action_space, steps: int, seed: int, out: Path):
    """Train as robomimic's scripts/train.py does (seeding, data, epochs, LR schedule); returns its RolloutPolicy."""
    import robomimic.utils.train_utils as TrainUtils
    from robomimic.algo import RolloutPolicy

    config = robomimic_config(variant, dataset, obs_keys, steps, seed, out)
    model, loader, _ = build_robomimic(config, action_space)
    for epoch in range(1, config.train.num_epochs + 1):
        TrainUtils.run_epoch(model=model, data_loader=loader, epoch=epoch, num_steps=config.experiment.epoch_every_n_steps)
        model.on_epoch_end(epoch)
    return RolloutPolicy(model)


class RobomimicPolicy:
    """A robomimic RolloutPolicy as a stochact SamplingPolicy, so `stochact.evaluation.evaluate` rolls it out in our tasks.

    robomimic samples from torch's global generator; `evaluate`'s generator is unused, and `reseed` seeds the
    global one before each evaluation instead.
    """

    method = "robomimic"

    def __init__(self, rollout_policy, observation_space, action_space):
        from gymnasium import spaces

        self.rollout_policy = rollout_policy
        self.observation_space = observation_space
        self.action_space = action_space
        self._dict_obs = isinstance(observation_space, spaces.Dict)
        self._nvec = action_space.nvec if isinstance(action_space, spaces.MultiDiscrete) else None
        self.rollout_policy.start_episode()  # robomimic's non-recurrent policies keep no state between steps

    @staticmethod
    def reseed(seed: int) -> None:
        import torch

        torch.manual_seed(seed)

    def act(self, observation) -> np.ndarray:
        """One observation (unbatched) -> one action in the action space's layout."""
        from stochact.data.hdf5 import ARRAY_OBS_KEY

        ob = {k: np.asarray(v) for k, v in observation.items()} if self._dict_obs else {ARRAY_OBS_KEY: np.asarray(observation)}
        action = np.asarray(self.rollout_policy(ob), dtype=np.float64).reshape(-1)
        if self._nvec is not None:
            index = np.rint((np.clip(action, -1, 1) + 1) / 2 * (self._nvec - 1))
            return index.astype(self.action_space.dtype)
        return np.clip(action, self.action_space.low, self.action_space.high).astype(self.action_space.dtype)

    def sample(self, observations, generator=None) -> np.ndarray:
        rows = len(next(iter(observations.values()))) if self._dict_obs else len(observations)
        pick = (lambda i: {k: v[i] for k, v in observations.items()}) if self._dict_obs else (lambda i: observations[i])
        return np.stack([self.act(pick(i)) for i in range(rows)])


# ----------------------------------------------------------------------------------------------- the grid
def obs_keys(observation_space) -> list[str]:
    from gymnasium import spaces

    from stochact.data.hdf5 import ARRAY_OBS_KEY

    return list(observation_space.spaces) if isinstance(observation_space, spaces.Dict) else [ARRAY_OBS_KEY]


def batch_one_latency_ms(act, observations: list) -> float:
    """Median wall time of one batch-1 action, over `LATENCY_CALLS` observations from the demonstrations."""
    times = []
    for i in range(LATENCY_CALLS):
        obs = observations[i % len(observations)]
        start = time.perf_counter()
        act(obs)
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def demo_observations(demos, count: int) -> list:
    """The first `count` single observations of the demonstrations, unbatched."""
    n = min(count, len(demos))
    if isinstance(demos.observations, dict):
        return [{k: v[i] for k, v in demos.observations.items()} for i in range(n)]
    return [demos.observations[i] for i in range(n)]


def run_cell(cell: PeerCell, dataset: Path, work: Path) -> dict[str, Any]:
    import torch
    from gymnasium import spaces

    from stochact.data.hdf5 import load_demonstrations
    from stochact.evaluation.evaluate import evaluate

    torch.set_num_threads(1)
    demos, info = load_demonstrations(dataset)
    start = time.perf_counter()
    rollout_policy = train_robomimic(
        cell.variant, dataset, obs_keys(info.observation_space), info.action_space, cell.steps, cell.seed,
        work / cell.name,
    )
    train_s = time.perf_counter() - start
    policy = RobomimicPolicy(rollout_policy, info.observation_space, info.action_space)
    latency_ms = batch_one_latency_ms(policy.act, demo_observations(demos, LATENCY_CALLS))
    match = None
    if isinstance(info.action_space, spaces.MultiDiscrete):  # categorical actions: how often a draw repeats the demonstrated action
        match = float(np.mean([np.array_equal(policy.act(obs), action)
                               for obs, action in zip(demo_observations(demos, len(demos)), demos.actions)]))
    policy.reseed(cell.eval_seed)
    result = evaluate(policy, cell.env_id, cell.env_kwargs, episodes=cell.episodes, seed=cell.eval_seed, num_envs=1,
                      fidelity=None)
    return {
        "task": cell.task, "variant": cell.variant, "seed": cell.seed, "env_id": cell.env_id, "steps": cell.steps,
        "batch_size": BATCH_SIZE, "demos": len(info.episodes), "samples": len(demos), "eval_seed": cell.eval_seed,
        "episodes": cell.episodes, "successes": result.successes, "success_rate": result.success_rate,
        "completion_time_mean_s": result.completion_time_mean_s, "failures": result.failures,
        "train_s": round(train_s, 1), "latency_ms": round(latency_ms, 3),
        "demo_action_match": None if match is None else round(match, 3),
    }


def our_cells(tasks: list[str], variants: list[str], seeds: int, episodes: int, out: Path) -> list[tuple[PeerCell, Path]]:
    """Cells on our tasks, with the reproduction's demonstrations (collected into OUT/data like `stochact reproduce`)."""
    from stochact.experiments.reproduce import ReproduceConfig, ensure_dataset, plan

    config = ReproduceConfig(tasks=tuple(tasks), methods=("independent",), seeds=seeds, episodes=episodes, out=out)
    jobs = []
    for cell in plan(config):
        dataset = ensure_dataset(out, cell)
        for variant in variants:
            jobs.append((PeerCell(cell.task, variant, cell.seed, cell.env_id, cell.env_kwargs, cell.steps, episodes,
                                  cell.eval_seed), dataset))
    return jobs


def fetch_cells(variants: list[str], seeds: int, episodes: int, out: Path) -> list[tuple[PeerCell, Path]]:
    """Cells on the Fetch tasks, with bench_external.py's demonstrations, budget and evaluation seeds."""
    import bench_external

    from stochact.data.collect import collect

    jobs = []
    for task in bench_external.TASKS:
        name = task.split(":")[-1]
        dataset = out / "data" / f"{name}.hdf5"
        if not dataset.is_file():
            dataset.parent.mkdir(parents=True, exist_ok=True)
            collect(task, bench_external.DEMOS, seed=0, out=dataset, progress=False)
        for seed in range(seeds):
            for variant in variants:
                jobs.append((PeerCell(name, variant, seed, task, {}, bench_external.STEPS, episodes,
                                      bench_external.EVAL_SEED + 1000 * seed), dataset))
    return jobs


def pooled(records: list[dict[str, Any]]) -> dict[str, Any]:
    from stochact.evaluation.evaluate import wilson_interval

    wins, total = sum(r["successes"] for r in records), sum(r["episodes"] for r in records)
    low, high = wilson_interval(wins, total)
    times = [r["completion_time_mean_s"] for r in records if r.get("completion_time_mean_s") is not None]
    return {
        "success": round(wins / total, 3), "ci95": [round(low, 3), round(high, 3)], "seeds": len(records),
        "per_seed": [r["success_rate"] for r in records],
        "completion_time_s": round(float(np.mean(times)), 2) if times else None,
        "train_s": round(float(np.mean([r["train_s"] for r in records])), 1),
        "latency_ms": round(float(np.mean([r["latency_ms"] for r in records])), 3) if "latency_ms" in records[0] else None,
    }


# ----------------------------------------------------------------------------------------------- the table
OUR_RESULTS = Path(__file__).resolve().parent.parent / "docs" / "results" / "results.json"
OUR_FETCH_RESULTS = OUR_RESULTS.parent / "fetch_external_velocities.jsonl"
TABLE_HEADER = """# stochact's heads beside robomimic 0.3.0's BC policies

Written by `python benchmarks/peer_robomimic.py --out OUT --markdown docs/results/peers.md` from the grid's
`OUT/cells.jsonl`; how the grid ran, and what the figures say, is in docs/peers.md. Every policy is trained on the
same demonstrations (the reproduction's: 15 per arm task, 10 per car task, per seed; on the Fetch tasks
bench_external.py's 50, the same for every seed) for the same number of gradient steps at batch 64, and evaluated
on the same 50 episode seeds per training seed with the same success judgement. Success is pooled over the seeds
run, with its 95% Wilson interval. stochact's rows are the committed reproduction (docs/results/results.json) and
Fetch benchmark with Fetch's full observation, velocities included, as robomimic saw it
(docs/results/fetch_external_velocities.jsonl; training times there are from runs with 2 workers on 2 shared cores;
the reproduction's with 2 workers on 2 otherwise idle cores); robomimic's were trained with 1 worker on 2 shared
cores, so their times are inflated by the load.
Batch-1 latency is the median time of one action on demonstration observations, one thread, measured here for
both (stochact's on its untrained heads of the same architecture). On the arm tasks (MultiDiscrete actions)
robomimic is given each index as a continuous value scaled to [-1, 1], rounded to the nearest index at execution.
"""


def our_heads(task: str, results: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """The committed reproduction's cells of `task`, per method, as records `pooled` takes."""
    methods: dict[str, list[dict[str, Any]]] = {}
    for entry in results["cells"]:
        cell, result = entry["cell"], entry["result"]
        if cell["task"] == task:
            methods.setdefault(cell["method"], []).append({
                "successes": result["successes"], "episodes": result["episodes"], "success_rate": result["success_rate"],
                "completion_time_mean_s": result["completion_time_mean_s"], "train_s": result["train_seconds"],
                "eval_seed": result["seed"],
            })
    return methods


def our_fetch_heads(task: str) -> dict[str, list[dict[str, Any]]]:
    """bench_external.py's committed cells of the Fetch task named `task` (e.g. "FetchPush-v4"), per method."""
    methods: dict[str, list[dict[str, Any]]] = {}
    for record in map(json.loads, OUR_FETCH_RESULTS.read_text().splitlines()):
        if record.get("task", "").split(":")[-1] == task and "seed" in record and "successes" in record:
            methods.setdefault(record["method"], []).append({**record, "completion_time_mean_s": None})
    return methods


def our_latency_ms(dataset: Path, method: str, policy_kwargs: dict[str, Any]) -> float:
    """Batch-1 latency of one of our heads with the architecture it was run with (weights do not change it)."""
    import torch

    import stochact
    from stochact.data.hdf5 import load_demonstrations

    torch.set_num_threads(1)
    demos, info = load_demonstrations(dataset)
    policy = stochact.make_policy(method, info.observation_space, info.action_space, seed=0, demonstrations=demos, **policy_kwargs)
    policy.eval()
    generator = torch.Generator().manual_seed(0)
    batch_of_one = (lambda o: {k: v[None] for k, v in o.items()}) if isinstance(demos.observations, dict) else (lambda o: o[None])
    return batch_one_latency_ms(lambda o: policy.sample(batch_of_one(o), generator=generator),
                                demo_observations(demos, LATENCY_CALLS))


def _row(name: str, stats: dict[str, Any], time_metric: bool) -> str:
    low, high = stats["ci95"]
    per_seed = ", ".join(f"{rate:.0%}" for rate in stats["per_seed"])
    finish = ""
    if time_metric:
        finish = f" {stats['completion_time_s']:.1f} |" if stats["completion_time_s"] is not None else " — |"
    return (f"| {name} | {stats['seeds']} | {stats['success']:.1%} [{low:.0%}, {high:.0%}] | {per_seed} |{finish} "
            f"{stats['train_s']:.0f} | {stats['latency_ms']:.2f} |")


def write_table(log: Path, path: Path) -> None:
    """docs/results/peers.md's table: our heads (results.json, fetch_external_velocities.jsonl) beside the robomimic cells in
    `log`; the Fetch datasets are read from `log`'s folder (OUT/data/), where `--tasks fetch` collected them."""
    import bench_external

    from stochact.experiments.reproduce import TASKS

    results = json.loads(OUR_RESULTS.read_text())
    records = [json.loads(line) for line in log.read_text().splitlines()]
    data = log.parent / "data"
    sections = [(task, TASKS[task].metric == "time", our_heads(task, results), data / f"{task}-seed0.hdf5",
                 TASKS[task].policy_kwargs) for task in [*FIRST_TASKS, *(t for t in TASKS if t not in FIRST_TASKS)]]
    for task in (t.split(":")[-1] for t in bench_external.TASKS):
        sections.append((task, False, our_fetch_heads(task), data / f"{task}.hdf5", {}))
    lines = []
    for task, time_metric, ours, dataset, policy_kwargs in sections:
        extra = " mean time to finish (s) |" if time_metric else ""
        lines += ["", f"### {task}", "",
                  f"| policy | seeds | success [95% CI] | per seed |{extra} train s / run | batch-1 ms |",
                  "|---|---|---|---|" + ("---|" if time_metric else "") + "---|---|"]
        for method, mine in ours.items():
            stats = {**pooled(mine), "latency_ms": our_latency_ms(dataset, method, policy_kwargs)}
            lines.append(_row(f"stochact {method}", stats, time_metric))
        for variant in CONFIGS:
            cells = sorted((r for r in records if r["task"] == task and r["variant"] == variant), key=lambda r: r["seed"])
            done = [r for r in cells if "error" not in r]
            if done:
                lines.append(_row(f"robomimic {variant}", pooled(done), time_metric))
            for failed in (r for r in cells if "error" in r):
                lines.append(f"| robomimic {variant} seed {failed['seed']} | could not run: {failed['error']} |")
            if not cells and variant in VARIANTS:
                lines.append(f"| robomimic {variant} | not run (the grid's time ran out) |")
    path.write_text(TABLE_HEADER + "\n".join(lines) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="ours", help="'ours' (our five tasks), 'fetch', or comma-separated task names")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--out", type=Path, default=Path("runs/peers"))
    parser.add_argument("--markdown", type=Path, default=None, help="Only write the table from OUT/cells.jsonl here.")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "cells.jsonl"
    if args.markdown is not None:
        write_table(log, args.markdown)
        return

    variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in variants if v not in CONFIGS]
    if unknown:
        raise SystemExit(f"unknown variant(s) {unknown}; known: {', '.join(CONFIGS)}")
    from stochact.experiments.reproduce import TASKS

    if args.tasks == "fetch":
        jobs = fetch_cells(variants, args.seeds, args.episodes, args.out)
    else:
        tasks = [*FIRST_TASKS, *(t for t in TASKS if t not in FIRST_TASKS)] if args.tasks == "ours" else args.tasks.split(",")
        jobs = our_cells(tasks, variants, args.seeds, args.episodes, args.out)
        # Seed 0 of every first task before any second seed: a grid cut short still covers those tasks.
        jobs.sort(key=lambda job: (job[0].task not in FIRST_TASKS, job[0].seed, tasks.index(job[0].task)))
    done = {(r["task"], r["variant"], r["seed"]) for r in map(json.loads, log.read_text().splitlines())} if log.is_file() else set()
    records = []
    for cell, dataset in jobs:
        if (cell.task, cell.variant, cell.seed) in done:
            continue
        try:
            record = run_cell(cell, dataset, args.out / "robomimic")
        except Exception as err:  # a cell that cannot run is recorded with its reason; the grid goes on
            record = {"task": cell.task, "variant": cell.variant, "seed": cell.seed, "error": f"{type(err).__name__}: {err}"}
        print(json.dumps(record), flush=True)
        with log.open("a") as file:
            file.write(json.dumps(record) + "\n")
        records.append(record)
    everything = [json.loads(line) for line in log.read_text().splitlines()]
    for task in dict.fromkeys(c.task for c, _ in jobs):
        for variant in variants:
            mine = [r for r in everything if r["task"] == task and r["variant"] == variant and "error" not in r]
            if mine:
                print(json.dumps({"task": task, "variant": variant, **pooled(mine)}), flush=True)


if __name__ == "__main__":
    sys.exit(main())

"""The `stochact` command: collect demonstrations, train a method, evaluate it, analyse a dataset.

    stochact collect stochact/PushPen-v0 --episodes 15 --out runs/pushpen.hdf5
    stochact train runs/pushpen.hdf5 --method autoregressive --out runs/pushpen-ar
    stochact train runs/pushpen.hdf5 --method autoregressive --out runs/pushpen-ar --resume   # after a kill
    stochact eval runs/pushpen-ar --episodes 50
    stochact analyze runs/pushpen.hdf5 --out runs/pushpen-analysis
    stochact export runs/pushpen.hdf5 --format lerobot --out runs/pushpen-lerobot

A dataset is a robomimic-layout HDF5 file, a LeRobot v3.0 folder or a Minari dataset folder
(`stochact.data.formats`).

User errors (unknown task or method, missing or corrupt dataset, checkpoint that does not fit the task,
unwritable output, a non-finite number, a missing optional dependency, named with the extra that installs it) end
in one line `error: ...` on stderr and exit status 1, never a traceback; anything else is a bug and keeps its
traceback. Every output file is written by a rename into place (`stochact.outputs`), and `train` does not write
into a folder that holds anything but a finished run without --overwrite.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import json
import os
from functools import partial
from pathlib import Path
from typing import Any, Optional

import typer

import stochact
from stochact.config import RUN_FILE
from stochact.training.checkpoint import BEST, BEST_FILE, LAST
from stochact.envs.trust import module_of, trust_modules
from stochact.cli_errors import one_line_errors
from stochact.outputs import write_text
from stochact.model.policy import CONFIG_FILE

app = typer.Typer(
    name="stochact",
    help="Imitation learning from stochastic demonstrations: collect, train, evaluate, analyse.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

EVAL_FILE = "eval.json"
METRICS_FILE = "metrics.jsonl"

EXPERT_OPTIONS_HELP = (
    'JSON settings of the scripted demonstrator, e.g. \'{"OVERSHOOT": 0.5}\' for FetchPickAndPlace (its upper-case '
    "class constants; an unknown name lists them)."
)
SUCCESS_KEY_HELP = (
    "Info key that reports success, for a task whose signal is none of info['is_success'], info['success'], "
    "env.is_success()['task'] (its final step's value counts)."
)
SUCCESS_REWARD_HELP = "Count an episode as successful once a step's reward reaches this (instead of an info key)."
DATASET_HELP = "Dataset: robomimic-layout HDF5 file, LeRobot v3.0 folder or Minari dataset folder."
MAX_FPS = 1000
"""Highest frame rate `export` writes: far above any camera or control rate, and within every reader's integers."""
ANALYZE_MAX_SIDE = 64
"""`analyze` decodes LeRobot video at most this large: its features are 8x8 block averages anyway."""

TRUST_HELP = (
    "Let env ids that the dataset or run names import this module (ids of the form module:EnvId run its code); "
    "repeatable. stochact and gymnasium_robotics are trusted already."
)
ALLOW_EXTERNAL_HELP = (
    "Read an HDF5 file's external links, external raw storage and virtual datasets: bytes outside the file, "
    "refused by default."
)
MEMORY_BUDGET_HELP = "Most bytes the dataset's arrays may take in memory, e.g. 8G (default: half of the RAM free now)."

MAX_JSON_DEPTH = 16
"""Deepest nesting of a JSON option (--env-kwargs, --expert-options); settings are flat or nearly."""


def _json_object(text: str, option: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(f"{option} must be a JSON object, got {_preview(text)} ({err})") from None
    except RecursionError:
        raise ValueError(f"{option} is nested deeper than {MAX_JSON_DEPTH} levels; pass a flat JSON object") from None
    if not isinstance(value, dict):
        raise ValueError(f"{option} must be a JSON object, got {_preview(text)}")
    if _depth(value) > MAX_JSON_DEPTH:
        raise ValueError(f"{option} is nested deeper than {MAX_JSON_DEPTH} levels; pass a flat JSON object")
    return value


def _preview(text: str, limit: int = 80) -> str:
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _depth(value: Any) -> int:
    """Nesting depth of a parsed JSON value (a scalar is 0), counted without recursion."""
    deepest, level = 0, [(value, 0)]
    while level:
        item, depth = level.pop()
        deepest = max(deepest, depth)
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else ()
        level.extend((child, depth + 1) for child in children)
    return deepest


def _trust(modules: list[str] | None, *typed_env_ids: str | None) -> None:
    """Trust, for this run and the env processes it starts, the modules the user named and the modules of the env
    ids the user typed (a command line is the user asking; a file is not)."""
    trust_modules([*(modules or ()), *filter(None, (module_of(i) for i in typed_env_ids if i))])


MAX_SEED = 2**32 - 1
"""Largest --seed: numpy's legacy seeding, which some Gymnasium tasks use, takes 32-bit seeds."""


def _check_seed(seed: int, count: int = 1) -> None:
    """Refuse a --seed whose `count` consecutive seeds (one per episode) leave [0, MAX_SEED]."""
    if not 0 <= seed <= seed + count - 1 <= MAX_SEED:
        raise ValueError(f"--seed {seed} with {count} seed(s) after it leaves the seeds' range [0, {MAX_SEED}]")


def _writable_dir(path: Path) -> Path:
    """Create `path` (a folder) or raise OSError saying why it cannot be written."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".stochact-write-test-{os.getpid()}"  # per process: torchrun's processes probe together
        os.close(os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600))
        probe.unlink()
    except OSError as err:
        raise OSError(f"cannot write to output folder {path}: {err.strerror or err}") from None
    return path


def _check_run_folder(out: Path, resume: bool, overwrite: bool) -> None:
    """Refuse to train into a folder that holds something other than a finished stochact run (whose outputs a new
    run replaces one by one), unless --overwrite: a typo in --out must not turn someone's data into a run folder."""
    if overwrite or not out.is_dir():
        return
    if resume:
        return  # `stochact.training.checkpoint.restore` says what is missing
    if (out / RUN_FILE).is_file() and (out / CONFIG_FILE).is_file():
        return
    if (out / LAST).is_dir():
        raise ValueError(f"{out} holds an unfinished run: pass --resume to continue it, or --overwrite to start again")
    if any(out.iterdir()):
        raise ValueError(f"{out} is not empty and holds no finished stochact run; pick a new --out, or pass --overwrite")


@app.command()
def collect(
    task: str = typer.Argument(..., help="Gymnasium id of the task, e.g. stochact/Reach-v0 (or module:EnvId)."),
    episodes: int = typer.Option(..., "--episodes", "-n", min=1, help="Episodes to record."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataset file to write (.hdf5); overwritten."),
    seed: int = typer.Option(0, help="Episode i is reset with seed + i."),
    env_kwargs: str = typer.Option("{}", help='JSON keyword arguments for gymnasium.make, e.g. \'{"obs_mode": "state"}\'.'),
    require_success: bool = typer.Option(False, help="Skip failed demonstrations until N succeed."),
    success_key: Optional[str] = typer.Option(None, help=SUCCESS_KEY_HELP),
    success_reward: Optional[float] = typer.Option(None, help=SUCCESS_REWARD_HELP),
    expert_options: str = typer.Option("{}", help=EXPERT_OPTIONS_HELP),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Record the task's scripted demonstrator into a robomimic-layout HDF5 dataset."""
    with one_line_errors("collect"):
        from stochact.data.collect import collect as run_collect
        from stochact.evaluation.success import SuccessConfig

        _check_seed(seed, episodes)
        kwargs = _json_object(env_kwargs, "--env-kwargs")
        options = _json_object(expert_options, "--expert-options")
        success = SuccessConfig(success_key, success_reward)
        _writable_dir(out.parent)
        try:
            summary = run_collect(
                task, episodes, seed, out, env_kwargs=kwargs, progress=progress, require_success=require_success,
                success=success, expert_options=options,
            )
        except KeyboardInterrupt:
            from stochact.data.hdf5 import load_demonstrations

            kept = len(load_demonstrations(out, use_env=False)[1].episodes) if out.exists() else 0
            typer.echo(f"interrupted: {kept} finished episodes kept in {out}", err=True)
            raise typer.Exit(130) from None
    modes = ", ".join(f"{k} {v}" for k, v in sorted(summary.modes.items()))
    typer.echo(
        f"wrote {summary.episodes} episodes ({summary.samples} steps, {summary.successes} successful; modes: {modes}) to {out}"
    )


@app.command(
    context_settings={"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []},
    add_help_option=False,
)
def train(ctx: typer.Context) -> None:
    """Train one method on a dataset: stochact train DATASET --out FOLDER [--policy.method M] [--policy.head.X ...]
    (--help lists every option; `stochact.config`).

    Writes the final policy, metrics.jsonl and run.json (the settled settings and the task) to --out, the latest
    checkpoint to --out/last and the best policy by validation to --out/best. Under torchrun
    (`torchrun --nproc_per_node=N -m stochact train ...`) the N processes share each batch and rank 0 writes the
    outputs (docs/scaling.md).
    """
    from stochact.training import distributed

    with one_line_errors("train"):
        from stochact.config import parse_train_command

        command = parse_train_command(ctx.args)
    with one_line_errors("train"), distributed.process_group():
        run, history, samples = _train_run(command)
    if history is None:
        return
    best = f"; best by {_best_summary(run.out / BEST)}" if (run.out / BEST).is_dir() else ""
    typer.echo(
        f"trained {run.policy.method} for {run.training.steps} steps on {samples} samples (final loss "
        f"{history[-1]['loss']:.4f}); saved to {run.out}{best}"
    )


def _train_run(command: Any) -> tuple[Any, list[dict[str, float]] | None, int]:
    """Settle `command.run` against its dataset, train it and write the run folder; returns the settled run, the
    metrics (None on a process other than rank 0) and the training samples."""
    from stochact.config import run_document, task_record
    from stochact.training.config import DEFAULT_BATCH_SIZE
    from stochact.data.streaming import StreamingConfig, StreamingDemonstrations, load_training_data, parse_size
    from stochact.model.policy import build_policy
    from stochact.training import distributed

    run, training = command.run, command.run.training
    if run.data.path is None:
        raise ValueError("train needs a dataset: stochact train DATASET --out FOLDER (or --data.path)")
    if run.out is None:
        raise ValueError("train needs an output folder: --out FOLDER")
    out, dataset = run.out, run.data.path.resolve()
    run = dataclasses.replace(run, data=dataclasses.replace(run.data, path=dataset))
    if distributed.is_main():  # rank 0 alone writes; another rank's probe file would look like someone's data
        _check_run_folder(out, command.resume, command.overwrite)
        _writable_dir(out)
        if training.tensorboard is not None:
            _writable_dir(training.tensorboard)
    if training.tensorboard is not None and importlib.util.find_spec("tensorboard") is None:
        raise ModuleNotFoundError("tensorboard", name="tensorboard")
    _trust(list(run.data.trust_env_module))
    budget = parse_size(run.data.memory_budget) if run.data.memory_budget is not None else None
    demos, info = load_training_data(
        dataset, streaming=run.data.streaming, memory_budget=budget, allow_external=run.data.allow_external_storage
    )
    batch_size = training.batch_size or DEFAULT_BATCH_SIZE
    if batch_size > max(len(demos), DEFAULT_BATCH_SIZE):  # rather than allocate a batch of that many rows
        raise ValueError(
            f"training.batch_size {batch_size} is larger than {dataset}'s {len(demos)} samples; pass at most "
            f"{max(len(demos), DEFAULT_BATCH_SIZE)}"
        )
    run = dataclasses.replace(
        run,
        data=dataclasses.replace(run.data, streaming=isinstance(demos, StreamingDemonstrations)),
        training=dataclasses.replace(training, batch_size=batch_size),
    )
    training = run.training
    policy = build_policy(run.policy, info.observation_space, info.action_space, training.seed, demos.actions)
    run = dataclasses.replace(run, policy=policy.config)  # settled against the dataset
    history = stochact.train(
        policy, demos, **training.train_options(), log_path=out / METRICS_FILE, progress=command.progress,
        episode_index=info.episode_index(), validation=training.validation(info.env_args), checkpoint_dir=out,
        resume=command.resume, streaming=StreamingConfig(num_workers=run.data.workers),
    )
    if not distributed.is_main():
        return run, None, len(demos)
    policy.save(out)
    typer.echo(f"actions: {policy.action_bins.describe()}")  # exact bins, smooth bins with their position, values
    task = task_record(info, dataset, len(demos))
    for folder in (out, out / BEST):
        if folder.is_dir() and not folder.is_symlink():  # a `best` of this run is a folder of its own
            write_text(folder / RUN_FILE, run_document(run, task))
    return run, history, len(demos)


def _best_summary(directory: Path) -> str:
    best = json.loads((directory / BEST_FILE).read_text())
    scores = ", ".join(f"{name} {best[name]:.4g}" for name in ("val_success", "val_loss") if name in best)
    return f"{best['criterion']}: step {best['step']} ({scores}) in {directory}"


def read_task(directory: Path) -> dict[str, Any]:
    """The task `train` recorded in a run folder's run.json (its env_args: env_name None when the dataset named no
    env), checked."""
    from stochact.config import read_run_file

    path = directory / RUN_FILE
    task = read_run_file(path).get("task")
    try:
        if not isinstance(task, dict):
            raise TypeError("task is not an object")
        env_args = task["env_args"]
        if not isinstance(env_args, dict):
            raise TypeError("env_args is not an object")
        for name, kind in (("env_name", str), ("env_kwargs", dict), ("expert_options", dict)):
            if env_args.get(name) is not None and not isinstance(env_args[name], kind):
                raise TypeError(f"env_args.{name} is not a {'string' if kind is str else 'JSON object'}")
        modes = task.get("demonstration_modes")
        if modes is not None and not (isinstance(modes, dict) and all(
            isinstance(count, int) and not isinstance(count, bool) and count >= 0 for count in modes.values()
        )):
            raise TypeError("demonstration_modes is not an object of episode counts")
    except (KeyError, TypeError) as err:
        raise ValueError(f"{path} is damaged ({type(err).__name__}: {str(err)[:100]}); retrain or fix its task") from None
    return task


@app.command("eval")
def eval_command(
    directory: Path = typer.Argument(..., help="Folder written by `stochact train`."),
    episodes: int = typer.Option(50, "--episodes", "-n", min=1, help="Evaluation episodes."),
    seed: int = typer.Option(0, help="Episode i is reset with seed + i."),
    video: Optional[Path] = typer.Option(None, help="Write a GIF or MP4 of two rollouts here."),
    num_envs: Optional[int] = typer.Option(None, min=1, help="Parallel envs (default: one per CPU core)."),
    fidelity: bool = typer.Option(True, help="Compare with the demonstrator's action distribution."),
    diagnose: bool = typer.Option(
        True, help="Check mixture collapse and off-support actions on visited states against the training dataset."
    ),
    success_key: Optional[str] = typer.Option(None, help=SUCCESS_KEY_HELP),
    success_reward: Optional[float] = typer.Option(None, help=SUCCESS_REWARD_HELP),
    max_steps: Optional[int] = typer.Option(
        None, min=1, help="Time limit per episode (required for a task registered without one; overrides one)."
    ),
    env: Optional[str] = typer.Option(
        None, help="Gymnasium id to evaluate in, instead of the env the dataset names (required when it names none)."
    ),
    env_kwargs: Optional[str] = typer.Option(None, help="JSON keyword arguments for --env (default: the dataset's)."),
    expert_options: Optional[str] = typer.Option(
        None, help=EXPERT_OPTIONS_HELP + " The fidelity check's demonstrator (default: the dataset's)."
    ),
    trust_env_module: Optional[list[str]] = typer.Option(None, help=TRUST_HELP),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Roll a trained policy out in its task; writes eval.json beside the checkpoint and prints a summary.

    Under torchrun the processes share the episodes and rank 0 writes the report (docs/scaling.md).
    """
    from stochact.training import distributed

    with one_line_errors("eval"), distributed.process_group():
        from stochact.data.formats import load_dataset
        from stochact.evaluation.evaluate import FidelityConfig, evaluate
        from stochact.evaluation.success import SuccessConfig

        _check_seed(seed, episodes + 2)  # the fidelity and video passes seed their generators with seed + 1, + 2
        success = SuccessConfig(success_key, success_reward)
        _trust(trust_env_module, env)
        task = read_task(directory)
        env_args = task["env_args"]
        env_name = env or env_args.get("env_name")
        if not env_name:
            raise ValueError(
                f"the dataset {task.get('dataset', '')} names no environment to evaluate in; pass --env ENV_ID "
                "(a Gymnasium id whose spaces match the dataset's)"
            )
        kwargs = _json_object(env_kwargs, "--env-kwargs") if env_kwargs is not None else env_args.get("env_kwargs") or {}
        options = (
            _json_object(expert_options, "--expert-options") if expert_options is not None
            else env_args.get("expert_options") or {}
        )
        policy = stochact.load_policy(directory)
        demonstrations = None
        if diagnose and distributed.is_main():
            dataset = Path(task.get("dataset", ""))
            if dataset.exists():
                demonstrations = load_dataset(dataset, use_env=False)[0]
            else:
                typer.echo(f"note: training dataset {dataset} not found; no support diagnostics", err=True)
        result = evaluate(
            policy,
            env_name,
            kwargs,
            episodes,
            seed=seed,
            num_envs=num_envs,
            video=video,
            success=success,
            max_steps=max_steps,
            fidelity=FidelityConfig() if fidelity else None,
            expert_fn=partial(stochact.make_expert, options=options),
            demonstrations=demonstrations,
            demonstration_modes=task.get("demonstration_modes"),
            progress=progress,
        )
        if not distributed.is_main():
            return
        result.to_json(directory / EVAL_FILE)
    typer.echo(result.summary())
    typer.echo(f"wrote {directory / EVAL_FILE}")


@app.command()
def analyze(
    dataset: Path = typer.Argument(..., help=DATASET_HELP),
    out: Optional[Path] = typer.Option(
        None, "--out", "-o", help="Folder for report.html, the histograms and stochasticity.json."
    ),
    memory_budget: Optional[str] = typer.Option(None, help=MEMORY_BUDGET_HELP),
    trust_env_module: Optional[list[str]] = typer.Option(None, help=TRUST_HELP),
    allow_external_storage: bool = typer.Option(False, help=ALLOW_EXTERNAL_HELP),
) -> None:
    """Is the dataset stochastic given the observation, and are its action dimensions independent?"""
    with one_line_errors("analyze"):
        from stochact.analysis.page import write_report
        from stochact.analysis.stochasticity import analyze as run_analyze

        if out is not None:
            _writable_dir(out)
        _trust(trust_env_module)
        demos, info = _load_dataset(dataset, memory_budget, allow_external_storage, max_side=ANALYZE_MAX_SIDE)
        report = run_analyze(demos, out, action_space=info.action_space, episode_index=info.episode_index())
        page = write_report(report, out, str(dataset)) if out is not None else None
    typer.echo(report.verdict)
    typer.echo(f"analysis: {report.seconds:.1f} s")
    if page is not None:
        typer.echo(f"report: {page}")


@app.command()
def export(
    dataset: Path = typer.Argument(..., help=DATASET_HELP),
    fmt: str = typer.Option("lerobot", "--format", "-f", help="Output format; one of: lerobot."),
    out: Path = typer.Option(..., "--out", "-o", help="New folder for the exported dataset."),
    fps: Optional[int] = typer.Option(
        None, min=1, help="Frames per second (default: the source's LeRobot fps, else the env's control rate)."
    ),
    task: str = typer.Option("", help="Language instruction stored as every frame's task."),
    environment_keys: Optional[str] = typer.Option(
        None,
        help="Comma-separated vector observation keys that LeRobot sees as observation.environment_state "
        "(default: object_state, achieved_goal, desired_goal where present; a flat observation is 'observation').",
    ),
    state_keys: Optional[str] = typer.Option(
        None,
        help="Comma-separated vector observation keys that LeRobot sees as observation.state (default: every "
        "vector not in the environment state); a key may be in both.",
    ),
    memory_budget: Optional[str] = typer.Option(None, help=MEMORY_BUDGET_HELP),
    trust_env_module: Optional[list[str]] = typer.Option(None, help=TRUST_HELP),
    allow_external_storage: bool = typer.Option(False, help=ALLOW_EXTERNAL_HELP),
) -> None:
    """Write a dataset in another tool's format (LeRobot v3.0: parquet, MP4 video, JSON metadata)."""
    with one_line_errors("export"):
        from stochact.data.formats import dataset_format
        from stochact.data.lerobot import export_lerobot, read_info

        if fmt != "lerobot":
            raise ValueError(f"unknown export format {fmt!r}; known formats: lerobot")
        if fps is not None and fps > MAX_FPS:
            raise ValueError(f"--fps must be at most {MAX_FPS} frames per second, got {fps}")
        _trust(trust_env_module)
        demos, info = _load_dataset(dataset, memory_budget, allow_external_storage)
        if fps is None:
            source_fps = read_info(dataset)["fps"] if dataset_format(dataset) == "lerobot" else _control_rate(info)
            fps = max(1, round(source_fps))  # LeRobot stores a whole number of frames per second
            if fps != source_fps:
                typer.echo(f"note: {dataset} runs at {source_fps:g} fps; exported at {fps} fps (pass --fps to choose)",
                           err=True)
        export_lerobot(demos, info, out, fps=fps, task=task, environment_keys=_key_list(environment_keys),
                       state_keys=_key_list(state_keys))
    typer.echo(f"wrote {len(info.episodes)} episodes ({len(demos)} frames at {fps} fps) as a LeRobot v3.0 dataset to {out}")


def _key_list(keys: str | None) -> list[str] | None:
    return None if keys is None else [key for key in keys.split(",") if key]


def _load_dataset(dataset: Path, memory_budget: str | None, allow_external: bool, **options: Any):
    from stochact.data.formats import load_dataset
    from stochact.data.streaming import parse_size

    budget = parse_size(memory_budget) if memory_budget is not None else None
    return load_dataset(dataset, memory_budget=budget, allow_external=allow_external, **options)


def _control_rate(info) -> float:
    """Steps per second of the dataset's env (its render_fps, else 1 / dt)."""
    from stochact.envs import make_env

    if not info.env_name:
        raise ValueError("the dataset names no environment to take the frame rate from; pass --fps")
    try:
        env = make_env(info.env_name, info.env_kwargs)
    except ValueError as err:
        raise ValueError(f"cannot make {info.env_name} to take the frame rate from ({err}); pass --fps") from None
    try:
        rate = env.metadata.get("render_fps") or 1 / getattr(env.unwrapped, "dt")
    except AttributeError:
        raise ValueError(f"{info.env_name} declares neither render_fps nor dt; pass --fps") from None
    finally:
        env.close()
    return float(rate)


# Commands that live in other modules, each exposing `register(app)`: teleoperation and the car link
# and the paper reproduction. A module not present in this install is skipped.
PLUGINS = ("stochact.link.cli", "stochact.experiments.reproduce", "stochact.robots.cli")


def _register_plugins() -> None:
    for name in PLUGINS:
        if importlib.util.find_spec(name) is not None:
            importlib.import_module(name).register(app)


_register_plugins()

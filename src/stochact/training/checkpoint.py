"""Training checkpoints: everything a killed run needs to continue exactly where it stopped.

A run folder holds:

    last/   the latest checkpoint: model.safetensors + policy.json (a policy folder `load_policy` reads),
            training.pt (optimiser states, RNG states, the weight average if any; tensors and plain containers only, loaded with
            weights_only=True) and training.json (steps done, the run's key, the logged metrics, the best score)
    best/   the policy with the best validation score so far (`stochact.training.validation` says which score), with
            best.json (its step and score)

Each folder is written under a temporary name and swapped in, so a kill at any moment leaves the previous
complete `last` (or the new one) in place. Resuming restores weights, optimisers and every RNG the loop draws
from (torch's global CPU and CUDA generators and the batch sampler's generator; the loop uses no numpy or Python
randomness), so a resumed CPU run ends bit-identical to an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import torch

from stochact.training.averaging import WeightAverage
from stochact.outputs import atomic_open, write_text
from stochact.model.policy import Policy, load_policy

DEFAULT_CHECKPOINT_EVERY = 500
"""Steps between checkpoints. With the default networks one costs about 16-19 ms, one or two CPU training steps of a
vector task (benchmarks/bench_checkpoint.py), so 500 keeps the overhead under 0.3% on CPU and under 5% for steps
down to 0.8 ms (a GPU), while a kill loses at most 500 steps."""
LAST, BEST = "last", "best"
STATE_FILE = "training.pt"
PROGRESS_FILE = "training.json"
BEST_FILE = "best.json"
CHECKPOINT_FORMAT = "stochact-training/1"


@dataclass
class Progress:
    """The JSON half of a checkpoint: where the run stands."""

    step: int = 0
    """Gradient steps done."""
    history: list[dict[str, float]] = field(default_factory=list)
    """Metrics logged so far (what `train` returns)."""
    best: dict[str, Any] | None = None
    """The best validation result so far (`stochact.training.validation.Selection`), None before the first."""


def run_key(policy: Policy, **settings: Any) -> dict[str, Any]:
    """What must match for a checkpoint to be resumed: the model's configuration and the training settings."""
    config = {k: v for k, v in policy.config_dict().items() if k != "stochact_version"}
    return json.loads(json.dumps({"policy": config, **settings}))


def saved_step(run_dir: str | os.PathLike) -> int | None:
    """Steps done at the run's last checkpoint; None without one."""
    path = Path(run_dir) / LAST / PROGRESS_FILE
    _recover(path.parent)
    return json.loads(path.read_text())["step"] if path.is_file() else None


def remove_best(run_dir: str | os.PathLike) -> None:
    """Remove a previous run's `best`, so that a fresh run's `best` is never an older run's; `train` calls it once
    the fresh run's first checkpoint is complete."""
    directory = Path(run_dir) / BEST
    for path in (directory, *_sidecars(directory)):
        _remove(path)


def save(
    run_dir: Path,
    policy: Policy,
    optimizers: dict[str, torch.optim.Optimizer],
    batches: torch.Generator,
    progress: Progress,
    key: dict[str, Any],
    average: WeightAverage | None = None,
) -> None:
    """Write `last` (see the module docstring), replacing the previous one atomically."""
    state = {
        "optimizers": {name: optimizer.state_dict() for name, optimizer in optimizers.items()},
        "rng": _rng_state(policy.device, batches),
    }
    if average is not None:
        state["average"] = average.state_dict()
    record = {"format": CHECKPOINT_FORMAT, "key": key, "step": progress.step, "history": progress.history, "best": progress.best}

    def write(directory: Path) -> None:
        policy.save(directory)
        with atomic_open(directory / STATE_FILE, "wb") as file:
            torch.save(state, file)
        write_text(directory / PROGRESS_FILE, json.dumps(record))

    _write_folder(run_dir / LAST, write)


def save_best(run_dir: Path, policy: Policy, best: dict[str, Any]) -> None:
    def write(directory: Path) -> None:
        policy.save(directory)
        write_text(directory / BEST_FILE, json.dumps(best, indent=2))

    _write_folder(run_dir / BEST, write)


def restore(
    run_dir: Path,
    policy: Policy,
    optimizers: dict[str, torch.optim.Optimizer],
    batches: torch.Generator,
    key: dict[str, Any],
    steps: int,
    average: WeightAverage | None = None,
) -> Progress:
    """Load `last` into the policy, optimisers and RNGs; a missing, finished or different run is a ValueError."""
    directory = run_dir / LAST
    if saved_step(run_dir) is None:
        raise ValueError(f"nothing to resume in {run_dir}: no checkpoint there (train without --resume)")
    record = json.loads((directory / PROGRESS_FILE).read_text())
    if record.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{directory / PROGRESS_FILE} is not a {CHECKPOINT_FORMAT} checkpoint")
    if differences := _differences(record["key"], key):
        raise ValueError(f"cannot resume {run_dir}: the run was started with different settings ({'; '.join(differences)})")
    if record["step"] >= steps:
        raise ValueError(f"cannot resume {run_dir}: the run already finished its {steps} steps")
    policy.load_state_dict(load_policy(directory, policy.device).state_dict())
    state = torch.load(directory / STATE_FILE, map_location="cpu", weights_only=True)
    for name, optimizer in optimizers.items():
        optimizer.load_state_dict(state["optimizers"][name])
    _set_rng_state(state["rng"], policy.device, batches)
    if average is not None:
        average.load_state_dict(state["average"])
    return Progress(record["step"], record["history"], record["best"])


@contextlib.contextmanager
def preserved_rng(device: torch.device) -> Iterator[None]:
    """Run a side computation (validation, rollouts) without moving the training run's global RNG."""
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        yield


def _rng_state(device: torch.device, batches: torch.Generator) -> dict[str, torch.Tensor]:
    state = {"torch": torch.get_rng_state(), "batches": batches.get_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, torch.Tensor], device: torch.device, batches: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    batches.set_state(state["batches"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def _differences(stored: Any, current: Any, path: str = "") -> list[str]:
    """Readable 'name: old -> new' entries for the settings that differ between two run keys."""
    if isinstance(stored, dict) and isinstance(current, dict):
        return [d for k in sorted(set(stored) | set(current)) for d in _differences(stored.get(k), current.get(k), f"{path}{k}.")]
    return [] if stored == current else [f"{path.rstrip('.')}: {stored!r} -> {current!r}"]


def _sidecars(directory: Path) -> tuple[Path, Path]:
    """The temporary folder a new version is written to, and the one the old version waits in during the swap."""
    return directory.with_name(f".{directory.name}.new"), directory.with_name(f".{directory.name}.old")


def _write_folder(directory: Path, write: Callable[[Path], None]) -> None:
    """Write a folder under a temporary name, then swap it in: `directory` is always absent-and-recoverable or
    complete, never half-written."""
    new, old = _sidecars(directory)
    _recover(directory)
    _remove(new)
    new.mkdir(parents=True)
    write(new)
    _remove(old)
    if directory.exists() or directory.is_symlink():
        os.replace(directory, old)
    os.replace(new, directory)
    _remove(old)


def _remove(path: Path) -> None:
    """Delete a file or folder tree if present; a symbolic link is removed itself, never what it points to."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.is_dir():
        shutil.rmtree(path)


def _recover(directory: Path) -> None:
    """Finish a swap a kill interrupted between its two renames: the old version comes back."""
    _, old = _sidecars(directory)
    if not directory.exists() and old.exists():
        os.replace(old, directory)

"""Roll a policy out in its task and measure it: success (Wilson interval) judged by the task's own
convention, returns and episode lengths, completion time, failures, mode entropy, and the joint-action
fidelity to the task's demonstrator on the states the policy visits.

The episodes themselves run in vector envs (`stochact.evaluation.rollout`); success is judged as `stochact.evaluation.success`
describes, and where an env reports no success signal the result says so (`success_rate` None) instead of
scoring it 0%.
"""

from __future__ import annotations

import json
import math
import os
from collections import Counter
from dataclasses import asdict, dataclass, field, fields, replace
from functools import partial
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import gymnasium
import numpy as np
import torch
from gymnasium import spaces

from stochact.training import distributed
from stochact.analysis.diagnostics import DiagnosticsConfig, DiagnosticsResult, MixtureCollapse, diagnose
from stochact.analysis.fidelity import continuous_off_support_rate, energy_distance, off_support_rate, total_variation
from stochact.data.demonstrations import Demonstrations
from stochact.data.collect import env_action, expert_seed, make_env, run_expert_episode
from stochact.experts import make_expert
from stochact.experts.base import Expert
from stochact.outputs import write_bytes, write_text
from stochact.evaluation.rollout import EpisodeRecord, SamplingPolicy, make_actor, run_episodes
from stochact.evaluation.success import BUILTIN_CONVENTIONS, JudgeSuccess, SuccessConfig

SUCCESS_NOT_REPORTED = "success_not_reported"
"""Failure reason of an episode in which the env reported no success while it did in others of the run
(an env that reports success only when it happens)."""


@dataclass(frozen=True)
class FidelityConfig:
    """The separate single-env pass comparing the policy's joint action distribution with the demonstrator's."""

    episodes: int = 2
    """Policy rollouts (seeds seed, seed + 1, ...) whose visited states are measured."""
    samples: int = 64
    """Draws of the policy (and, for continuous experts, of the demonstrator) per state. The reported
    `floor` is the distance this many of the demonstrator's own draws get, i.e. the estimator's noise."""
    max_states: int = 60
    """Stop measuring after this many states (rollouts still finish). Bounds the cost: a policy without
    `sample_many` encodes `samples` copies of each observation (0.17 s per state for 64 arm images on
    one CPU core)."""

    def __post_init__(self):
        for name in ("episodes", "samples", "max_states"):
            if getattr(self, name) < 1:
                raise ValueError(f"FidelityConfig.{name} must be >= 1, got {getattr(self, name)}")


@dataclass
class FidelityResult:
    """Distance between the policy's and the demonstrator's action distributions at the policy's states.

    `floor` is the same statistic for `samples` draws of the demonstrator against itself: the value a
    perfect policy would get with this many samples (the estimators are biased upwards).
    """

    metric: str
    """"total_variation" (discrete actions, exact expert distribution) or "energy_distance" (continuous)."""
    mean: float
    std: float
    floor: float
    off_support_rate: float | None
    """Fraction of policy samples the demonstrator never takes in that state; for continuous actions, those
    farther than `stochact.analysis.fidelity.DEFAULT_TOLERANCE` from all of its draws."""
    states: int
    episodes: int
    samples_per_state: int


@dataclass
class EvalResult:
    """Every number `stochact eval` reports; `to_json`/`from_json` round-trip it (and read older files)."""

    env_name: str
    env_kwargs: dict[str, Any]
    method: str | None
    episodes: int
    seed: int
    num_envs: int
    max_steps: int | None
    """The time limit imposed on the env (`--max-steps`); None: its registered one."""
    success_key: str | None
    """The info key the user named for success (`--success-key`), if any."""
    success_reward_threshold: float | None
    """The reward the user said means success (`--success-reward`), if any."""
    success_source: str | None
    """The convention that judged success (`stochact.evaluation.success`); None when the env reported none."""
    successes: int | None
    success_rate: float | None
    """None when the env reported no success signal: there is no rate to give, not a rate of 0."""
    success_ci95: tuple[float, float] | None
    """Wilson score interval for the success probability."""
    return_mean: float | None
    """Mean of the episodes' summed rewards (None only in files written before returns were recorded)."""
    return_std: float | None
    """Sample standard deviation of the same; None with fewer than two episodes."""
    length_mean: float | None
    """Mean episode length in steps (None only in files written before lengths were summarised)."""
    length_std: float | None
    dt: float | None
    """The env's seconds per step; None when it has no `dt`, and times are then given in steps only."""
    completion_steps_mean: float | None
    """Mean step at which successful episodes succeeded (`EpisodeRecord.success_step`); None without successes."""
    completion_steps_std: float | None
    completion_time_mean_s: float | None
    """The same in seconds (steps x dt); None without successes or without dt."""
    completion_time_std_s: float | None
    """Sample standard deviation of the same; None with fewer than two successes."""
    failures: dict[str, int]
    """Unsuccessful episodes per reason (`stochact.evaluation.success.failure_reason`); empty without a success signal."""
    modes: dict[str, int]
    """Successful episodes per mode (all of the task's MODES listed, zeros included)."""
    mode_entropy: float | None
    """H(mode) / log(len(MODES)) over successful episodes: 1 = modes used evenly, 0 = one mode; None if < 2 modes."""
    fidelity: FidelityResult | None
    mode_shares: dict[str, float] | None = None
    """Each mode's share of the successful episodes that report one (`modes` normalised); None without any."""
    demonstration_mode_shares: dict[str, float] | None = None
    """The same over the demonstrations' episodes (`evaluate`'s `demonstration_modes`), to compare with
    `mode_shares`: a policy that keeps the demonstrators' styles matches them; None when not given."""
    mode_switches_mean: float | None = None
    """Mean over episodes of how often the env's per-step mode changed (`info["mode_switches"]` at the episode's
    end): a policy that keeps one style per episode switches as rarely as its demonstrator; None where the env
    reports no per-step mode."""
    demonstrator_mode_switches_mean: float | None = None
    """The same for the task's demonstrator on the first episodes' seeds (`demonstrator_mode_switches`); None
    without a demonstrator or a per-step mode."""
    diagnostics: DiagnosticsResult | None = None
    """Mixture collapse and off-support actions on visited states, when the demonstrations were given."""
    records: list[EpisodeRecord] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_json(self, path: str | os.PathLike | None = None) -> str:
        """The result as JSON text; also written to `path` when given."""
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            write_text(path, text + "\n")
        return text

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EvalResult:
        """Rebuild a result, including older eval.json files (fields they lack get `_ADDED_FIELDS`) and the
        reproduction's records (keys beside the result's own, such as training time, are ignored)."""
        names = {f.name for f in fields(cls)}
        data = {**_ADDED_FIELDS, **{k: v for k, v in data.items() if k in names}}
        data["success_ci95"] = tuple(data["success_ci95"]) if data["success_ci95"] is not None else None
        data["fidelity"] = FidelityResult(**data["fidelity"]) if data.get("fidelity") else None
        if data.get("diagnostics"):
            diagnostics = dict(data["diagnostics"])
            diagnostics["mixtures"] = [MixtureCollapse(**m) for m in diagnostics.get("mixtures", [])]
            data["diagnostics"] = DiagnosticsResult(**diagnostics)
        data["records"] = [EpisodeRecord(**record) for record in data.get("records", [])]
        return cls(**data)

    @classmethod
    def from_json(cls, path: str | os.PathLike) -> EvalResult:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def summary(self) -> str:
        """A few human-readable lines."""
        if self.success_rate is None:
            conventions = ", ".join(c.name for c in BUILTIN_CONVENTIONS)
            lines = [
                f"{self.env_name}: no success signal (the env reports none of {conventions}); "
                "returns and episode lengths only (name one with --success-key KEY or --success-reward R)"
            ]
        else:
            low, high = self.success_ci95
            lines = [
                f"{self.env_name}: success {self.successes}/{self.episodes} = {self.success_rate:.0%} "
                f"(95% CI {low:.0%}-{high:.0%}) by {self.success_source}"
            ]
        if self.return_mean is not None:
            lines.append(
                f"return {self.return_mean:.3g}{_spread(self.return_std, '.3g')}, "
                f"episode length {self.length_mean:.1f}{_spread(self.length_std, '.1f')} steps"
            )
        if self.completion_time_mean_s is not None:
            spread = _spread(self.completion_time_std_s, ".1f")
            lines.append(f"completion time {self.completion_time_mean_s:.1f}{spread} s (successful episodes)")
        elif self.completion_steps_mean is not None:
            spread = _spread(self.completion_steps_std, ".1f")
            lines.append(f"completion time {self.completion_steps_mean:.1f}{spread} steps (successful episodes; the env has no dt)")
        if self.failures:
            lines.append("failures: " + ", ".join(f"{k} {v}" for k, v in sorted(self.failures.items())))
        if self.mode_entropy is not None:
            counts = ", ".join(f"{k} {v}" for k, v in self.modes.items())
            lines.append(f"mode entropy {self.mode_entropy:.2f} ({counts})")
        if self.mode_shares is not None and self.demonstration_mode_shares is not None:
            shares = ", ".join(f"{k} {v:.0%} (demonstrations {self.demonstration_mode_shares.get(k, 0.0):.0%})"
                               for k, v in self.mode_shares.items())
            lines.append(f"mode shares of successes: {shares}")
        if self.mode_switches_mean is not None:
            demonstrator = self.demonstrator_mode_switches_mean
            versus = "demonstrator not measured" if demonstrator is None else f"demonstrator {demonstrator:.2f}"
            lines.append(f"mode switches per episode {self.mode_switches_mean:.2f} ({versus})")
        if self.fidelity is not None:
            f = self.fidelity
            off = f", off-support {f.off_support_rate:.1%}" if f.off_support_rate is not None else ""
            lines.append(f"{f.metric} to demonstrator {f.mean:.3f} (floor {f.floor:.3f}) over {f.states} states{off}")
        if self.diagnostics is not None:
            d = self.diagnostics
            lines.append(f"off the demonstrated support: {d.off_support_rate:.1%} of sampled actions over {d.states} visited states")
            lines += d.warnings
        return "\n".join(lines)


_ADDED_FIELDS: dict[str, Any] = {
    "max_steps": None,
    "success_key": None,
    "success_reward_threshold": None,
    "success_source": BUILTIN_CONVENTIONS[0].name,  # before conventions were told apart, only it was read
    "return_mean": None,
    "return_std": None,
    "length_mean": None,
    "length_std": None,
    "dt": None,
    "completion_steps_mean": None,
    "completion_steps_std": None,
}
"""What an eval.json written before these fields existed means by leaving them out."""


def _spread(std: float | None, spec: str) -> str:
    return f" ± {std:{spec}}" if std is not None else ""


def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    """Mean (None without values) and sample standard deviation (None with fewer than two)."""
    array = np.asarray(values, dtype=np.float64)
    return (float(array.mean()) if len(array) else None, float(array.std(ddof=1)) if len(array) > 1 else None)


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval; unlike the normal approximation it stays inside [0, 1] and is sane at 0 or n."""
    if trials < 1 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1, got {successes}/{trials}")
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def demonstration_mode_counts(modes: Iterable[str | None]) -> dict[str, int]:
    """Episodes per mode of a dataset's episodes (`[e.mode for e in DatasetInfo.episodes]`), those without one
    left out."""
    return dict(Counter(mode for mode in modes if mode is not None))


def mode_shares(counts: Mapping[str, int]) -> dict[str, float] | None:
    """Each mode's share of the counted episodes (every mode of `counts` listed); None when none is counted."""
    total = sum(counts.values())
    return {mode: count / total for mode, count in counts.items()} if total else None


def mode_entropy(modes: list[str | None], known_modes: tuple[str, ...]) -> float | None:
    """Normalised entropy of the modes taken (None entries ignored); None for a task with < 2 modes."""
    if len(known_modes) < 2:
        return None
    counts = np.array([sum(m == k for m in modes) for k in known_modes], dtype=np.float64)
    if counts.sum() == 0:
        return None
    p = counts[counts > 0] / counts.sum()
    return max(0.0, float(-(p * np.log(p)).sum() / math.log(len(known_modes))))  # no -0.0


def evaluate(
    policy: SamplingPolicy,
    env_name: str,
    env_kwargs: Mapping[str, Any] | None = None,
    episodes: int = 50,
    seed: int = 0,
    num_envs: int | None = None,
    video: str | os.PathLike | None = None,
    *,
    success: SuccessConfig = SuccessConfig(),
    max_steps: int | None = None,
    fidelity: FidelityConfig | None = FidelityConfig(),
    demonstrations: Demonstrations | None = None,
    diagnostics: DiagnosticsConfig | None = DiagnosticsConfig(),
    video_episodes: int = 2,
    expert_fn: Callable[[gymnasium.Env, int | None], Expert] = make_expert,
    progress: bool = False,
    demonstration_modes: Mapping[str, int] | None = None,
    demonstrator_episodes: int = 20,
) -> EvalResult:
    """Roll `policy` out for `episodes` episodes of `env_name` (a Gymnasium id, possibly `module:EnvId`).

    `num_envs` defaults to one env per CPU core (at most `episodes`); 1 runs in-process. `success` names
    the success signal where the env's is not a built-in convention. `max_steps` imposes a time limit
    (required for an env registered without one, which might otherwise never end an episode). Fidelity is
    skipped when `fidelity` is None or `expert_fn` has no demonstrator for the task. Given the policy's
    `demonstrations`, a `diagnostics` pass reports mixture collapse and the share of sampled actions off
    the demonstrated support on the states the policy visits. `video` (.gif or
    .mp4) records the first `video_episodes` episodes of a separate single-env pass. `demonstration_modes` (the
    demonstrations' episodes per mode, `demonstration_mode_counts`) puts their shares beside the policy's. Where
    the env reports a per-step mode, the policy's mode switches per episode are put beside its demonstrator's,
    measured on `demonstrator_episodes` episodes (seeds seed, seed + 1, ...; the datasets keep no per-step mode).

    Under torchrun the episodes are split between the processes, each with `num_envs` envs (default: its
    share of the cores), and every process returns all of them; the fidelity, diagnostics and video passes
    run on rank 0 only.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if num_envs is not None and num_envs < 1:
        raise ValueError(f"num_envs must be >= 1 or None (one per CPU core), got {num_envs}")
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps must be >= 1 or None (the env's own time limit), got {max_steps}")
    env_kwargs = dict(env_kwargs or {})
    make_kwargs = env_kwargs if max_steps is None else {**env_kwargs, "max_episode_steps": max_steps}
    probe = make_env(env_name, make_kwargs)
    try:
        check_compatible(policy.observation_space, probe.observation_space, "observation")
        check_compatible(policy.action_space, probe.action_space, "action")
        if getattr(probe.spec, "max_episode_steps", None) is None:
            raise ValueError(f"{env_name} has no registered time limit, so an episode may never end; pass --max-steps N (max_steps=N)")
        if fidelity is not None and not has_demonstrator(probe, expert_fn):
            fidelity = None
        known_modes = tuple(getattr(probe.unwrapped, "MODES", ()))
        dt = getattr(probe.unwrapped, "dt", None)
        dt = None if dt is None else float(dt)
    finally:
        probe.close()
    num_envs = min(num_envs or max(1, (os.cpu_count() or 1) // distributed.world_size()), episodes)
    records, sources = _run_share(
        policy, partial(_judged_env, env_name, make_kwargs, success), episodes, seed, num_envs, dt,
        f"eval {env_name}" if progress and distributed.is_main() else None,
    )

    judged = any(r.success is not None for r in records)
    successes = [r for r in records if r.success]
    failures = Counter(r.failure for r in records if r.success is False)
    if judged:
        failures.update(SUCCESS_NOT_REPORTED for r in records if r.success is None)
    modes = Counter(r.mode for r in successes if r.mode is not None)
    return_mean, return_std = _mean_std([r.episode_return for r in records])
    length_mean, length_std = _mean_std([r.steps for r in records])
    completion_steps = [r.success_step for r in successes]
    steps_mean, steps_std = _mean_std(completion_steps)
    time_mean, time_std = _mean_std([step * dt for step in completion_steps] if dt is not None else [])
    fidelity_result = None
    main = distributed.is_main()
    if fidelity is not None and main:
        fidelity_result = measure_fidelity(policy, env_name, make_kwargs, seed, fidelity, expert_fn)
    switches = [r.mode_switches for r in records if r.mode_switches is not None]
    demonstrator_switches = None
    if switches and main and demonstrator_episodes > 0:
        demonstrator_switches = demonstrator_mode_switches(env_name, make_kwargs, seed, demonstrator_episodes, expert_fn)
    diagnostics_result = None
    if diagnostics is not None and demonstrations is not None and main:
        diagnostics_result = diagnose(policy, env_name, make_kwargs, demonstrations, seed, diagnostics)
    if video is not None and main:
        record_video(policy, env_name, make_kwargs, video, seed, video_episodes)
    return EvalResult(
        env_name=env_name,
        env_kwargs=env_kwargs,
        method=getattr(policy, "method", None),
        episodes=episodes,
        seed=seed,
        num_envs=num_envs,
        max_steps=max_steps,
        success_key=success.key,
        success_reward_threshold=success.reward_threshold,
        success_source=", ".join(sorted(sources)) or None,
        successes=len(successes) if judged else None,
        success_rate=len(successes) / episodes if judged else None,
        success_ci95=wilson_interval(len(successes), episodes) if judged else None,
        return_mean=return_mean,
        return_std=return_std,
        length_mean=length_mean,
        length_std=length_std,
        dt=dt,
        completion_steps_mean=steps_mean,
        completion_steps_std=steps_std,
        completion_time_mean_s=time_mean,
        completion_time_std_s=time_std,
        failures=dict(sorted(failures.items())),
        modes={mode: modes.get(mode, 0) for mode in known_modes} | dict(modes),
        mode_entropy=mode_entropy([r.mode for r in successes], known_modes),
        fidelity=fidelity_result,
        mode_shares=mode_shares({mode: modes.get(mode, 0) for mode in known_modes} | dict(modes)),
        demonstration_mode_shares=mode_shares(dict(demonstration_modes)) if demonstration_modes is not None else None,
        mode_switches_mean=float(np.mean(switches)) if switches else None,
        demonstrator_mode_switches_mean=demonstrator_switches,
        diagnostics=diagnostics_result,
        records=records,
    )


def _run_share(
    policy: SamplingPolicy, make_env: Callable[[], gymnasium.Env], episodes: int, seed: int, num_envs: int,
    dt: float | None, progress_label: str | None,
) -> tuple[list[EpisodeRecord], set[str]]:
    """`run_episodes` for this process's share of the episodes (all of them in one process), gathered from every
    process in episode order. Episode i is reset with seed + i whichever process runs it."""
    share = distributed.shard(episodes)
    records: list[EpisodeRecord] = []
    sources: set[str] = set()
    if share:
        records, sources = run_episodes(
            policy, make_env, len(share), seed + share.start, min(num_envs, len(share)), dt, progress_label
        )
    records = [replace(record, episode=record.episode + share.start) for record in records]
    gathered = distributed.all_gather((records, sources))
    return [record for part, _ in gathered for record in part], set().union(*(part for _, part in gathered))


def _judged_env(env_name: str, env_kwargs: Mapping[str, Any], success: SuccessConfig) -> gymnasium.Env:
    """One rollout worker's env (module level, so spawned workers can unpickle it)."""
    return JudgeSuccess(make_env(env_name, env_kwargs), success)


def check_compatible(policy_space: spaces.Space, env_space: spaces.Space, what: str) -> None:
    """Raise ValueError unless a policy trained on `policy_space` can act in an env with `env_space`.

    Layouts must match (types, keys, shapes, categories); Box bounds may differ, because a dataset's
    inferred spaces take their bounds from the data.
    """
    problem = _space_mismatch(policy_space, env_space)
    if problem is not None:
        raise ValueError(f"the policy's {what} space does not match the task's: {problem}")


def _space_mismatch(a: spaces.Space, b: spaces.Space, where: str = "") -> str | None:
    if type(a) is not type(b):
        return f"{where or 'space'} is {type(a).__name__} for the policy but {type(b).__name__} for the task"
    if isinstance(a, spaces.Dict):
        if set(a.spaces) != set(b.spaces):
            return f"keys {sorted(a.spaces)} (policy) vs {sorted(b.spaces)} (task)"
        for key in a.spaces:
            if (problem := _space_mismatch(a[key], b[key], f"{where}[{key!r}]")) is not None:
                return problem
        return None
    if isinstance(a, spaces.Tuple):
        if len(a.spaces) != len(b.spaces):
            return f"{len(a.spaces)} (policy) vs {len(b.spaces)} (task) Tuple entries"
        for i, (sa, sb) in enumerate(zip(a.spaces, b.spaces)):
            if (problem := _space_mismatch(sa, sb, f"{where}[{i}]")) is not None:
                return problem
        return None
    if isinstance(a, spaces.Box):
        if a.shape != b.shape or a.dtype != b.dtype:
            return f"{where or 'Box'} has shape {a.shape} {a.dtype} (policy) vs {b.shape} {b.dtype} (task)"
        return None
    return None if a == b else f"{where or 'space'} is {a} (policy) vs {b} (task)"


def _repeat(obs: Any, n: int) -> Any:
    """One observation -> a batch of n copies."""
    if isinstance(obs, dict):
        return {k: np.repeat(np.asarray(v)[None], n, axis=0) for k, v in obs.items()}
    return np.repeat(np.asarray(obs)[None], n, axis=0)


def _batch_of_one(obs: Any) -> Any:
    return _repeat(obs, 1)


def _draws(policy: SamplingPolicy, obs: Any, n: int, generator: torch.Generator) -> np.ndarray:
    """(n, D) policy actions for one observation; `policy.sample_many(obs, n, generator=...)`, where the
    policy has it, encodes the observation once instead of n times."""
    sample_many = getattr(policy, "sample_many", None)
    if sample_many is not None:
        actions = sample_many(obs, n, generator=generator)
    else:
        actions = policy.sample(_repeat(obs, n), generator=generator)
    return np.asarray(actions).reshape(n, -1)


def demonstrator_mode_switches(
    env_name: str,
    env_kwargs: Mapping[str, Any],
    seed: int,
    episodes: int,
    expert_fn: Callable[[gymnasium.Env, int | None], Expert] = make_expert,
) -> float | None:
    """Mean mode switches per episode (`info["mode_switches"]`) of the task's demonstrator over `episodes`
    episodes seeded seed, seed + 1, ...; None when the task has no demonstrator or reports no per-step mode."""
    env = make_env(env_name, env_kwargs)
    try:
        if not has_demonstrator(env, expert_fn):
            return None
        counts = [run_expert_episode(env, seed + i, expert_fn)[3].get("mode_switches") for i in range(episodes)]
    finally:
        env.close()
    counts = [int(count) for count in counts if count is not None]
    return float(np.mean(counts)) if counts else None


def has_demonstrator(env: gymnasium.Env, expert_fn: Callable[[gymnasium.Env, int | None], Expert]) -> bool:
    """Whether `expert_fn` has a demonstrator for `env`'s task (stochact's own answer where it has none); a
    demonstrator that exists but refuses `expert_fn`'s settings (an unknown name) raises its ValueError, so that a
    mistyped option stops evaluation before any rollout instead of dropping the fidelity figure."""
    try:
        expert_fn(env, None)
    except ValueError:
        try:
            make_expert(env)
        except ValueError:
            return False
        raise
    return True


def measure_fidelity(
    policy: SamplingPolicy,
    env_name: str,
    env_kwargs: Mapping[str, Any],
    seed: int,
    config: FidelityConfig,
    expert_fn: Callable[[gymnasium.Env, int | None], Expert] = make_expert,
) -> FidelityResult | None:
    """At each state the policy visits (first `config.max_states` of `config.episodes` rollouts), compare
    `config.samples` policy draws with the demonstrator: TV and off-support against its exact
    distribution when it has one, else energy distance to as many of its draws. None without a demonstrator.
    A chunked policy is sampled afresh at every state (each draw a fresh chunk's first action): the pass compares
    per-state action distributions, not executed chunks."""
    env = make_env(env_name, env_kwargs)
    generator = torch.Generator().manual_seed(seed + 1)
    distances: list[float] = []
    floors: list[float] = []
    off_support: list[float] = []
    metric = None
    try:
        try:
            expert = expert_fn(env, expert_seed(seed))
        except ValueError:
            return None  # no demonstrator for this task
        for i in range(config.episodes):
            obs, _ = env.reset(seed=seed + i)
            expert.reset()
            while True:
                if len(distances) < config.max_states:
                    samples = _draws(policy, obs, config.samples, generator)
                    try:
                        target = expert.action_distribution()
                    except NotImplementedError:
                        target = None
                    if target is not None:
                        metric = "total_variation"
                        own = np.asarray(expert.sample(config.samples)).reshape(config.samples, -1)
                        distances.append(total_variation(samples.astype(np.int64), target))
                        floors.append(total_variation(own.astype(np.int64), target))
                        off_support.append(off_support_rate(samples.astype(np.int64), target))
                    else:
                        metric = "energy_distance"
                        draws = np.asarray(expert.sample(2 * config.samples), dtype=np.float64)
                        draws = draws.reshape(2 * config.samples, -1)
                        reference, own = draws[: config.samples], draws[config.samples :]
                        distances.append(energy_distance(samples.astype(np.float64), reference))
                        floors.append(energy_distance(own, reference))
                        off_support.append(continuous_off_support_rate(samples, reference))
                    action = samples[0]
                else:
                    action = np.asarray(policy.sample(_batch_of_one(obs), generator=generator)).reshape(-1)
                obs, _, terminated, truncated, _ = env.step(env_action(action, env.action_space))
                if terminated or truncated:
                    break
    finally:
        env.close()
    if not distances:
        return None
    return FidelityResult(
        metric=metric,
        mean=float(np.mean(distances)),
        std=float(np.std(distances)),
        floor=float(np.mean(floors)),
        off_support_rate=float(np.mean(off_support)) if off_support else None,
        states=len(distances),
        episodes=config.episodes,
        samples_per_state=config.samples,
    )


def record_video(
    policy: SamplingPolicy,
    env_name: str,
    env_kwargs: Mapping[str, Any],
    path: str | os.PathLike,
    seed: int = 0,
    episodes: int = 2,
) -> Path:
    """Render `episodes` rollouts (seeds seed, seed + 1, ...) to a GIF or MP4, one after another."""
    import imageio.v3 as iio

    path = Path(path)
    if path.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"video path must end in .gif or .mp4, got {path}")
    env = make_env(env_name, {**env_kwargs, "render_mode": "rgb_array"})
    generator = torch.Generator().manual_seed(seed + 2)
    actor = make_actor(policy, 1)
    frames = []
    try:
        fps = int(env.metadata.get("render_fps") or round(1 / getattr(env.unwrapped, "dt", 0.2)))
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            actor.reset(0)
            frames.append(env.render())
            while True:
                action = np.asarray(actor.act(_batch_of_one(obs), generator=generator)).reshape(-1)
                obs, _, terminated, truncated, _ = env.step(env_action(action, env.action_space))
                frames.append(env.render())
                if terminated or truncated:
                    break
    finally:
        env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    extension = path.suffix.lower()
    timing = {"duration": 1000 / fps, "loop": 0} if extension == ".gif" else {"fps": fps}
    try:
        # Encoded in memory, then written by a rename: never through a link planted at `path`.
        write_bytes(path, iio.imwrite("<bytes>", np.stack(frames), extension=extension, **timing))
    except (ImportError, ValueError, OSError) as err:
        hint = ' (MP4 needs the formats extra: pip install "stochact[formats]"; or write a .gif)' if extension == ".mp4" else ""
        raise ValueError(f"cannot write video {path}: {str(err).splitlines()[0]}{hint}") from None
    return path

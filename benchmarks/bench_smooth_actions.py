"""The heads on smooth continuous actions from third-party controllers: Meta-World's scripted experts and LunarLander's.

    python benchmarks/bench_smooth_actions.py                                   # 3 tasks x 3 variants x 4 methods
    python benchmarks/bench_smooth_actions.py --suites metaworld-push --variants two-mode --methods autoregressive \\
        --policy-kwargs '{"num_bins": 128}' --label bins128                     # one lever, one cell per seed

Needs Meta-World (which pins mujoco 3.3.0: its own virtual environment) and Box2D (`gymnasium[box2d]`). Neither the
envs nor the experts are stochact's: Meta-World's `metaworld.policies` are proportional controllers towards
waypoints, and Gymnasium's `lunar_lander.heuristic` is a PD controller on angle and height. Their actions are smooth,
with atoms only where they saturate at the bounds. Each suite is demonstrated three ways: as the expert is
(deterministic), with Gaussian noise on its actions, and with a two-mode per-step perturbation (the same signed
push on every moving dimension, sign drawn each step), so the right answer is a joint with two modes. Only
successful demonstrations are kept. Every method is trained with the library's defaults (plus `--policy-kwargs`) and
rolled out on held-out episodes: Meta-World's tasks from another benchmark seed (goal and object positions the
demonstrations never saw), LunarLander's from episode seeds past the demonstrations'.

Prints one JSON line per cell (suite, variant, method, seed) and one per (suite, variant, method) with the pooled
success and its 95% Wilson interval, and appends them to docs/results/smooth_actions.jsonl (`--out`).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

METHODS = ("deterministic", "flow", "autoregressive", "independent")
VARIANTS = ("deterministic", "gaussian", "two-mode")
DEMOS = 50
STEPS = 3000
OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "smooth_actions.jsonl"


@dataclass(frozen=True)
class Suite:
    """A third-party task, its own expert and where its held-out episodes come from."""

    env_id: str
    demo_kwargs: dict
    """Env options for the demonstrations."""
    eval_kwargs: dict
    """Env options for the held-out episodes."""
    expert: Callable[[], Callable]
    """Builds the expert: a function (env, observation) -> action."""
    moving: tuple[int, ...]
    """The action dimensions the perturbations push (the gripper of Meta-World is left alone)."""
    max_steps: int
    success_threshold: float | None = None
    """A per-step reward that means success (LunarLander: +100 when the lander comes to rest); None: the env's own
    `info["success"]`."""


def _metaworld_expert(name: str) -> Callable[[], Callable]:
    def build():
        from metaworld import policies

        policy = getattr(policies, name)()
        return lambda env, obs: policy.get_action(obs)

    return build


def _lunar_expert():
    from gymnasium.envs.box2d.lunar_lander import heuristic

    return lambda env, obs: heuristic(env.unwrapped, obs)


def _metaworld(task: str, policy: str) -> Suite:
    # MT1's 50 goal/object layouts are drawn from its seed: seed 1's layouts are unseen in seed 0's demonstrations.
    return Suite("metaworld:Meta-World/MT1", {"env_name": task, "seed": 0}, {"env_name": task, "seed": 1},
                 _metaworld_expert(policy), (0, 1, 2), 150)


SUITES = {
    "metaworld-push": _metaworld("push-v3", "SawyerPushV3Policy"),
    "metaworld-pick-place": _metaworld("pick-place-v3", "SawyerPickPlaceV3Policy"),
    "lunarlander": Suite("LunarLander-v3", {"continuous": True}, {"continuous": True}, _lunar_expert, (0, 1), 1000,
                         success_threshold=50.0),
}
EVAL_SEED = 10_000
"""Held-out episodes reset with seeds from here on, the demonstrations with 0, 1, ..."""
NOISE_STD = 0.1
TWO_MODE_PUSH = 0.3


def collect(suite: Suite, variant: str, demos: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """`demos` successful episodes of the (perturbed) expert: observations, actions, episode index, and counts."""
    from stochact.envs import make_env

    env = make_env(suite.env_id, suite.demo_kwargs, max_episode_steps=suite.max_steps)
    expert = suite.expert()
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    observations, actions, episodes, tried, kept = [], [], [], 0, 0
    while kept < demos:
        obs, _ = env.reset(seed=seed * 100_000 + tried)
        tried += 1
        ep_obs, ep_act, success = [], [], False
        while True:
            action = np.asarray(expert(env, obs), dtype=np.float64)
            moving = list(suite.moving)
            if variant == "gaussian":
                action[moving] += rng.normal(0.0, NOISE_STD, len(moving))
            elif variant == "two-mode":
                action[moving] += TWO_MODE_PUSH * rng.choice([-1.0, 1.0])
            action = np.clip(action, low, high).astype(np.float32)
            ep_obs.append(np.asarray(obs, dtype=np.float32))
            ep_act.append(action)
            obs, reward, terminated, truncated, info = env.step(action)
            hit = reward >= suite.success_threshold if suite.success_threshold is not None else info.get("success")
            if hit:
                success = True
                break
            if terminated or truncated:
                break
        if success:
            observations += ep_obs
            actions += ep_act
            episodes += [kept] * len(ep_act)
            kept += 1
    env.close()
    return np.stack(observations), np.stack(actions), np.asarray(episodes), {"tried": tried, "kept": demos}


def quantisation(actions: np.ndarray, episode_index: np.ndarray, num_bins: int) -> dict:
    """How far plain bins (each decoded to its median) move the demonstrated actions, per dimension: the RMS of decode(encode(a)) - a
    against the dimension's std and against the expert's own step-to-step change within an episode (its
    corrections)."""
    import torch
    from gymnasium import spaces

    from stochact.model.action_bins import ActionBins, ActionConfig
    from stochact.model.spaces import ActionSpec

    space = spaces.Box(-1.0, 1.0, (actions.shape[1],), np.float32)
    bins = ActionBins(ActionSpec(space), ActionConfig(num_bins=num_bins, within_bin="median"), use_bins=True)
    tensor = torch.as_tensor(actions)
    bins.fit(tensor)
    error = (bins.decode(bins.encode(tensor)) - tensor).double().numpy()
    same_episode = episode_index[1:] == episode_index[:-1]
    change = np.diff(actions.astype(np.float64), axis=0)[same_episode]
    rms = lambda x: np.sqrt(np.mean(np.square(x), axis=0))  # noqa: E731
    return {"bins": num_bins, "exact": bins.exact,
            "quantisation_rms_over_std": np.round(rms(error) / np.maximum(actions.std(0), 1e-9), 4).tolist(),
            "quantisation_rms_over_step_change": np.round(rms(error) / np.maximum(rms(change), 1e-9), 4).tolist()}


def doctor(observations: np.ndarray, actions: np.ndarray, episode_index: np.ndarray) -> dict:
    """What `stochact analyze` says of the demonstrations: its answers and the head it recommends."""
    from gymnasium import spaces

    import stochact
    from stochact.analysis.stochasticity import analyze

    report = analyze(stochact.Demonstrations(observations, actions), episode_index=episode_index,
                     action_space=spaces.Box(-1.0, 1.0, (actions.shape[1],), np.float32))
    return {"doctor_stochastic": report.stochastic_answer, "doctor_independence": report.independence_answer,
            "recommendation": report.recommendation, "copycat": report.copycat}


def mode_fidelity(policy, suite: Suite, episodes: int, seed: int, draws: int = 16) -> dict:
    """How closely the policy's draws follow the two-mode demonstrator along its own rollouts. At each state it
    visits (held-out episodes), the demonstrator's two actions are known: the clean expert's action with every
    moving dimension pushed by +TWO_MODE_PUSH or by -TWO_MODE_PUSH together, clipped. Each of `draws` samples is
    scored by its RMS distance over the moving dimensions to the nearer of the two; a draw that mixes the signs
    (the independent head's failure) is about TWO_MODE_PUSH from both. Regression is not scored: its mean is meant
    to sit between the modes."""
    from stochact.envs import make_env

    env = make_env(suite.env_id, suite.eval_kwargs, max_episode_steps=suite.max_steps)
    expert, moving = suite.expert(), list(suite.moving)
    low, high = env.action_space.low[moving], env.action_space.high[moving]
    errors = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + 1000 * seed + episode)
        for _ in range(suite.max_steps):
            clean = np.asarray(expert(env, obs), dtype=np.float64)[moving]
            modes = np.stack([np.clip(clean + TWO_MODE_PUSH, low, high), np.clip(clean - TWO_MODE_PUSH, low, high)])
            samples = policy.sample(np.repeat(np.asarray(obs, np.float32)[None], draws, 0))
            distance = np.sqrt(np.square(samples[:, None, moving] - modes[None]).mean(-1)).min(1)  # (draws,)
            errors.append(distance)
            obs, reward, terminated, truncated, info = env.step(samples[0])
            hit = reward >= suite.success_threshold if suite.success_threshold is not None else info.get("success")
            if hit or terminated or truncated:
                break
    env.close()
    errors = np.concatenate(errors)
    return {"mode_error_median": round(float(np.median(errors)), 4), "mode_error_mean": round(float(errors.mean()), 4),
            "off_mode_share": round(float((errors > OFF_MODE).mean()), 4), "fidelity_draws": int(errors.size)}


OFF_MODE = 0.1
"""RMS distance from the nearer demonstrated mode beyond which a draw counts as off-mode (a third of the push)."""


def run_cell(suite_name: str, variant: str, method: str, seed: int, data: tuple, args, overrides: dict) -> dict:
    """Train `method` on the demonstrations `data` (observations, actions, episode index) and roll it out."""
    import torch

    import stochact
    from stochact.evaluation.evaluate import evaluate
    from stochact.evaluation.success import SuccessConfig

    torch.set_num_threads(1)
    suite = SUITES[suite_name]
    observations, actions, episode_index = data
    probe = stochact.envs.make_env(suite.env_id, suite.eval_kwargs)
    observation_space, action_space = probe.observation_space, probe.action_space
    probe.close()
    allowed = stochact.policy_options(method)
    kwargs = {k: v for k, v in overrides.items() if k in allowed}
    demos = stochact.Demonstrations(observations, actions)
    policy = stochact.make_policy(method, observation_space, action_space, seed=seed, demonstrations=demos, **kwargs)
    start = time.perf_counter()
    train_kwargs = json.loads(args.train_kwargs)
    stochact.train(policy, demos, steps=args.steps, seed=seed, progress=False, episode_index=episode_index,
                   **train_kwargs)
    train_s = time.perf_counter() - start
    success = SuccessConfig(reward_threshold=suite.success_threshold)
    result = evaluate(policy, suite.env_id, suite.eval_kwargs, episodes=args.episodes, seed=EVAL_SEED + 1000 * seed,
                      num_envs=1, success=success, max_steps=suite.max_steps, fidelity=None, diagnostics=None)
    fidelity = {}
    if variant == "two-mode" and method != "deterministic" and args.fidelity_episodes:
        fidelity = mode_fidelity(policy, suite, args.fidelity_episodes, seed)
    return {"suite": suite_name, "variant": variant, "method": method, "seed": seed, "label": args.label,
            "policy_kwargs": kwargs, "train_kwargs": train_kwargs, "steps": args.steps, "successes": result.successes, "episodes": args.episodes,
            "success_rate": result.success_rate, "train_s": round(train_s, 1),
            "eval_s": round(time.perf_counter() - start - train_s, 1),
            "representation": policy.action_bins.describe(), **fidelity}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suites", default=",".join(SUITES))
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--demos", type=int, default=DEMOS)
    parser.add_argument("--steps", type=int, default=STEPS)
    parser.add_argument("--policy-kwargs", default="{}", help="JSON overrides for make_policy, where a method has them.")
    parser.add_argument("--fidelity-episodes", type=int, default=5,
                        help="Two-mode cells: held-out episodes along which the draws are scored against the two "
                             "demonstrated modes (0: none).")
    parser.add_argument("--train-kwargs", default="{}", help="JSON overrides for stochact.train, e.g. an ema_decay.")
    parser.add_argument("--label", default="defaults", help="Names the setting in every line (a lever's name).")
    parser.add_argument("--out", type=Path, default=OUT, help="Append the JSON lines here.")
    parser.add_argument("--quantisation-only", action="store_true",
                        help="Only collect and measure the bins' quantisation error; train nothing.")
    parser.add_argument("--doctor", action="store_true",
                        help="Also run the dataset doctor (stochact analyze) on each demonstration set.")
    parser.add_argument("--num-bins", type=int, default=32, help="Bins for the quantisation measurement.")
    parser.add_argument("--summarise", action="store_true",
                        help="Only print --out's cells pooled per (suite, variant, method, label), with Wilson intervals.")
    args = parser.parse_args()
    os.environ.setdefault("STOCHACT_TRUST_ENV_MODULES", "metaworld")

    from stochact.outputs import write_text

    if args.summarise:
        for row in summarise(args.out):
            print(json.dumps(row), flush=True)
        return
    overrides = json.loads(args.policy_kwargs)

    def emit(record: dict) -> None:
        print(json.dumps(record), flush=True)
        previous = args.out.read_text() if args.out.exists() else ""
        write_text(args.out, previous + json.dumps(record) + "\n")  # appended as each cell ends: nothing is lost

    for suite_name in args.suites.split(","):
        for variant in args.variants.split(","):
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                observations, actions, episode_index, counts = collect(SUITES[suite_name], variant, args.demos, seed)
                emit({"suite": suite_name, "variant": variant, "demo_seed": seed, "samples": len(actions), **counts,
                      "distinct_values": [len(np.unique(actions[:, i])) for i in range(actions.shape[1])],
                      **quantisation(actions, episode_index, args.num_bins),
                      **(doctor(observations, actions, episode_index) if args.doctor else {})})
                if args.quantisation_only:
                    continue
                for method in args.methods.split(","):
                    emit(run_cell(suite_name, variant, method, seed, (observations, actions, episode_index), args,
                                  overrides))


def summarise(path: Path) -> list[dict]:
    """Per (suite, variant, method, label): successes pooled over the cells in `path`, with the Wilson interval."""
    from stochact.evaluation.evaluate import wilson_interval

    groups: dict[tuple, list[dict]] = {}
    for line in path.read_text().splitlines():
        record = json.loads(line)
        if "successes" in record:
            groups.setdefault((record["suite"], record["variant"], record["method"], record["label"]), []).append(record)
    rows = []
    for (suite, variant, method, label), cells in sorted(groups.items()):
        wins, total = sum(c["successes"] for c in cells), sum(c["episodes"] for c in cells)
        low, high = wilson_interval(wins, total)
        rows.append({"suite": suite, "variant": variant, "method": method, "label": label, "successes": wins,
                     "episodes": total, "ci95": [round(low, 3), round(high, 3)]})
    return rows


if __name__ == "__main__":
    main()

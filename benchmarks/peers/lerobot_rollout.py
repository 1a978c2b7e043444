"""Roll a policy that LeRobot trained out in a stochact task, judged as `stochact eval` judges ours.

The policy is one `lerobot-train` wrote (its `checkpoints/<step>/pretrained_model` folder) from a folder that
`stochact export --format lerobot` wrote; the export's `info.json["stochact"]["state_layout"]` says how the
env's observations become LeRobot's `observation.state` / `observation.environment_state`, and its cameras
become `observation.images.<key>`. LeRobot's own pre-processor (normalisation), `select_action` (with its
action queue: chunks are executed as LeRobot executes them) and post-processor run unchanged; this file only
converts observations in and actions out. A discrete action dimension, which LeRobot's policies regress as a
number, is rounded to the nearest category. Episodes, seeds and success are `stochact.evaluation.evaluate.evaluate`'s:
episode i is reset with seed + i, one env at a time (LeRobot's action queue is shared by the batch).

The line also gives, per state feature, the largest |value| each element took after LeRobot's normalisation over
the rollouts, beside the largest the demonstrations reach: whether a failing policy was fed states outside what
it trained on.

Run in the LeRobot venv (docs/peers.md); it prints one JSON line and writes it to --out when given:

    HF_HUB_OFFLINE=1 MUJOCO_GL=egl /tmp/stochact-lerobot/bin/python benchmarks/peers/lerobot_rollout.py \\
        --policy runs/act-reach/checkpoints/last/pretrained_model --dataset runs/reach-lerobot \\
        [--episodes 50] [--seed 0] [--out runs/act-reach/eval.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas
import torch
from gymnasium import spaces
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from stochact.data.lerobot import IMAGES_PREFIX, TASKS_FILE, read_info
from stochact.evaluation.evaluate import evaluate
from stochact.model.spaces import space_from_json


class LeRobotPolicy:
    """stochact's SamplingPolicy over a LeRobot policy: the observation and action spaces of the export, and an
    actor per rollout that keeps LeRobot's action queue between steps."""

    method = "lerobot"

    def __init__(self, policy_dir: Path, dataset: Path):
        info = read_info(dataset)
        stored = info.get("stochact") or {}
        if "state_layout" not in stored:
            raise ValueError(f"{dataset} was not written by `stochact export` (no stochact state_layout in meta/info.json)")
        self.layout: dict[str, list[tuple[str, int]]] = {name: [tuple(part) for part in parts] for name, parts in stored["state_layout"].items()}
        self.cameras = [name.removeprefix(IMAGES_PREFIX) for name, feature in info["features"].items() if feature["dtype"] == "video"]
        self.observation_space = space_from_json(stored["observation_space"])
        self.action_space = space_from_json(stored["action_space"])
        self.env_name, self.env_kwargs = stored["env_args"]["env_name"], stored["env_args"].get("env_kwargs") or {}
        config = PreTrainedConfig.from_pretrained(policy_dir)
        config.device = "cpu"
        self.policy = get_policy_class(config.type).from_pretrained(policy_dir, config=config).eval()
        self.preprocess, self.postprocess = make_pre_post_processors(
            config, pretrained_path=str(policy_dir), preprocessor_overrides={"device_processor": {"device": "cpu"}}
        )
        self.task = str(pandas.read_parquet(dataset / TASKS_FILE).index[0])  # the export gives every frame one task
        self.stats = json.loads((dataset / "meta" / "stats.json").read_text())
        self.largest_input: dict[str, np.ndarray] = {}
        """Per state feature, the largest |value| each element took after LeRobot's normalisation, over every step."""

    def batch(self, observations: Any) -> dict[str, Any]:
        """A batch of env observations as LeRobot's features: float32 vectors, (B, 3, H, W) images in [0, 1]."""
        if not isinstance(observations, dict):
            observations = {"observation": observations}
        batch: dict[str, Any] = {
            name: torch.from_numpy(np.concatenate([observations[key] for key, _ in parts], axis=1).astype(np.float32))
            for name, parts in self.layout.items()
        }
        for key in self.cameras:
            batch[IMAGES_PREFIX + key] = torch.from_numpy(observations[key]).permute(0, 3, 1, 2).float() / 255
        batch["task"] = [self.task] * len(next(iter(batch.values())))
        return batch

    def to_env(self, actions: torch.Tensor) -> np.ndarray:
        """LeRobot's actions in the env's layout; MultiDiscrete dimensions rounded to their nearest category."""
        actions = actions.detach().cpu().numpy()
        if isinstance(self.action_space, spaces.MultiDiscrete):
            return np.clip(np.rint(actions), 0, self.action_space.nvec - 1).astype(self.action_space.dtype)
        return np.clip(actions, self.action_space.low, self.action_space.high).astype(self.action_space.dtype)

    def sample(self, observations: Any, generator: torch.Generator | None = None) -> np.ndarray:
        """One action from a fresh action queue."""
        return self.actor(1).act(observations, generator)

    def actor(self, num_envs: int) -> _Actor:
        if num_envs != 1:
            raise ValueError(f"a LeRobot policy keeps one action queue, so it acts in one env at a time; got {num_envs}")
        return _Actor(self)


class _Actor:
    """Acts through LeRobot's `select_action`, which pops the queued chunk and predicts a new one when empty."""

    def __init__(self, owner: LeRobotPolicy):
        self.owner = owner
        owner.policy.reset()

    def act(self, observations: Any, generator: torch.Generator | None = None) -> np.ndarray:
        with torch.inference_mode():
            inputs = self.owner.preprocess(self.owner.batch(observations))
            for name in self.owner.layout:
                seen = inputs[name].abs().amax(0).numpy()
                self.owner.largest_input[name] = np.maximum(self.owner.largest_input.get(name, seen), seen)
            action = self.owner.policy.select_action(inputs)
            return self.owner.to_env(self.owner.postprocess(action))

    def reset(self, slot: int) -> None:
        self.owner.policy.reset()


def demonstration_extremes(stats: dict[str, list[float]]) -> list[float]:
    """The largest |(x - mean) / std| each element took in the demonstrations (LeRobot's MEAN_STD normalisation,
    its default for state features): what the policy's inputs stayed within during training."""
    mean, std = np.asarray(stats["mean"]), np.asarray(stats["std"])
    reach = np.maximum(np.abs(np.asarray(stats["min"]) - mean), np.abs(np.asarray(stats["max"]) - mean))
    return np.round(reach / (std + 1e-8), 1).tolist()  # LeRobot divides by std + 1e-8


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", type=Path, required=True, help="lerobot-train's pretrained_model folder")
    parser.add_argument("--dataset", type=Path, required=True, help="the stochact export the policy trained on")
    parser.add_argument("--episodes", type=int, default=50, help="episodes, reset with seeds seed .. seed + episodes - 1")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--out", type=Path, default=None, help="also write the JSON line here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = LeRobotPolicy(args.policy, args.dataset)
    start = time.perf_counter()
    result = evaluate(policy, policy.env_name, policy.env_kwargs, episodes=args.episodes, seed=args.seed, num_envs=1,
                      fidelity=None, diagnostics=None)
    line = json.dumps({
        "bench": "lerobot_rollout",
        "policy": str(args.policy),
        "policy_type": policy.policy.config.type,
        "env_name": policy.env_name,
        "env_kwargs": policy.env_kwargs,
        "episodes": args.episodes,
        "seed": args.seed,
        "successes": result.successes,
        "success_rate": result.success_rate,
        "success_ci95": result.success_ci95,
        "failures": result.failures,
        "seconds": round(time.perf_counter() - start, 1),
        "largest_normalized_input": {name: np.round(seen, 1).tolist() for name, seen in policy.largest_input.items()},
        "largest_normalized_demonstration": {name: demonstration_extremes(policy.stats[name]) for name in policy.layout},
    })
    print(line)
    if args.out is not None:
        args.out.write_text(line + "\n")


if __name__ == "__main__":
    main()

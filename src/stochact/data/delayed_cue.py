"""A task no Markov policy can solve: the correct action depends on a cue shown `delay` steps before it is due.

Each episode lasts `delay + 1` steps. At step 0 the observation shows the cue c (-1 or +1, drawn 50/50); at
steps 1 .. delay - 1 it shows nothing; at step `delay` it shows only that the answer is due. The demonstrator waits
until then and answers c. Observation `Box(-1, 1, (2,))`: (cue, due), where cue is c at step 0 and 0 later, and
due is 1 at step `delay` and 0 before. Action `Discrete(3)`: 0 = answer -1, 1 = wait, 2 = answer +1.

At the answer step every episode's observation is the same (0, 1), so a policy that sees one observation answers
right half of the time at best; one that reads the last `delay + 1` observations (`EncoderConfig.n_obs_steps`)
sees the cue and can answer right every time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces

from stochact.data.demonstrations import Demonstrations

WAIT = 1
"""The action of every step before the answer."""


@dataclass
class DelayedCue:
    """Demonstrations of the delayed-cue task, with the episode boundaries a history policy trains on."""

    delay: int
    demonstrations: Demonstrations
    episode_index: np.ndarray
    """(N,) each row's episode."""
    observation_space: spaces.Box
    action_space: spaces.Discrete

    def success_rate(self, policy, episodes: int = 200, seed: int = 0) -> float:
        """Share of `episodes` fresh episodes (cues drawn from `seed`) in which `policy` answers its cue right,
        all run at once through `policy.actor(episodes)`, as evaluation runs env slots."""
        cues = np.random.default_rng(seed).choice([-1.0, 1.0], size=episodes).astype(np.float32)
        actor = policy.actor(episodes)
        generator = torch.Generator().manual_seed(seed)
        for slot in range(episodes):
            actor.reset(slot)
        for step in range(self.delay + 1):
            action = actor.act(observations(cues, step, self.delay), generator=generator)
        return float(np.mean(np.asarray(action).reshape(-1) == answers(cues)))


def observations(cues: np.ndarray, step: int, delay: int) -> np.ndarray:
    """(E, 2) observations of E episodes with these cues at `step`."""
    cue = cues if step == 0 else np.zeros_like(cues)
    due = np.full_like(cues, float(step == delay))
    return np.stack([cue, due], axis=1).astype(np.float32)


def answers(cues: np.ndarray) -> np.ndarray:
    """The right answer (action) for each cue."""
    return np.where(cues > 0, 2, 0)


def delayed_cue(seed: int = 0, delay: int = 3, episodes: int = 200) -> DelayedCue:
    """`episodes` demonstrations of the task, cues drawn from `seed`; rows are episode by episode, in time order."""
    if delay < 1 or episodes < 1:
        raise ValueError(f"delay and episodes must be >= 1, got delay={delay}, episodes={episodes}")
    cues = np.random.default_rng(seed).choice([-1.0, 1.0], size=episodes).astype(np.float32)
    steps = [observations(cues, step, delay) for step in range(delay + 1)]  # delay + 1 of (E, 2)
    obs = np.stack(steps, axis=1).reshape(-1, 2)  # (E * (delay + 1), 2), episode-major
    actions = np.stack([np.full(episodes, WAIT)] * delay + [answers(cues)], axis=1).reshape(-1)
    return DelayedCue(
        delay=delay,
        demonstrations=Demonstrations(obs, actions.astype(np.int64)),
        episode_index=np.repeat(np.arange(episodes), delay + 1),
        observation_space=spaces.Box(-1.0, 1.0, (2,), np.float32),
        action_space=spaces.Discrete(3),
    )

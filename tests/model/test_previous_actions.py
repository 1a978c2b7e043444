"""The previous actions as an input (`previous_actions`): built within episodes in training, fed back by the actor
in the same layout, kept in checkpoints, refused where they cannot be built; and a choice no observation shows,
which every stochastic head keeps with them and loses without."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.data.streaming import StreamingConfig, load_training_data
from stochact.model.encoders import EncoderConfig
from stochact.model.previous_actions import demonstrated_previous_actions

SMALL = {"trunk_sizes": (32,), "feature_dim": 16}
BLANK = spaces.Box(-1.0, 1.0, (3,), np.float32)
CHOICES = spaces.Discrete(3)
EPISODES, STEPS = 60, 8
SLOW_TO_LEARN = {"gan": 800, "wgan": 800, "diffusion": 800}
"""Training steps of the heads that need more than 300 (the adversarial ones, diffusion)."""


def _keep_your_choice(seed: int = 0) -> tuple[stochact.Demonstrations, np.ndarray]:
    """Each demonstrator picks one of three actions at its episode's start and repeats it; the observation is blank
    throughout, so only the previous action says which was picked."""
    picks = np.random.default_rng(seed).integers(0, 3, EPISODES)
    demos = stochact.Demonstrations(np.zeros((EPISODES * STEPS, 3), np.float32), np.repeat(picks, STEPS))
    return demos, np.repeat(np.arange(EPISODES), STEPS)


def _method_params():
    for method in stochact.methods():
        if method == "deterministic":
            continue  # one action per observation: it can keep a choice but never make one
        marks = [pytest.mark.slow] if method in SLOW_TO_LEARN else []
        yield pytest.param(method, id=method, marks=marks)


def test_previous_actions_stay_in_their_episode_most_recent_first():
    actions = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0], [9.0, 10.0]])
    inputs = demonstrated_previous_actions(actions, np.array([0, 0, 0, 1, 1]), 2)
    expected = torch.tensor([
        [0, 0, 0, 0, 0, 0],
        [1, 2, 1, 0, 0, 0],
        [3, 4, 1, 1, 2, 1],
        [0, 0, 0, 0, 0, 0],  # a new episode: nothing before it
        [7, 8, 1, 0, 0, 0],
    ], dtype=torch.float32)
    torch.testing.assert_close(inputs, expected, rtol=0, atol=0)


@pytest.mark.parametrize("chunk_size", [1, 3])
def test_the_actor_feeds_back_what_it_executed_in_the_layout_training_reads(chunk_size, monkeypatch):
    """At each draw, a slot's input is exactly what training builds for that row from the actions the slot
    executed in its episode; a reset slot starts again from nothing while the other carries on."""
    rng = np.random.default_rng(0)
    box = spaces.Box(-1.0, 1.0, (2,), np.float32)
    demos = stochact.Demonstrations(np.zeros((40, 3), np.float32), rng.uniform(-1, 1, (40, 2)).astype(np.float32))
    policy = stochact.make_policy("independent", BLANK, box, previous_actions=2, chunk_size=chunk_size, **SMALL)
    stochact.train(policy, demos, steps=2, progress=False, episode_index=np.repeat(np.arange(5), 8))
    drawn = []  # (step, previous inputs of the slots that drew)
    draw = policy.draw_chunks
    monkeypatch.setattr(policy, "draw_chunks",
                        lambda *a, previous=None, **k: drawn.append((len(executed), previous)) or draw(*a, previous=previous, **k))
    actor, generator, executed = policy.actor(2), torch.Generator().manual_seed(0), []
    for step in range(6):
        if step == 3:
            actor.reset(0)  # both slots draw at step 3 either way: slot 1's chunk of 3 runs out then too
        executed.append(actor.act(np.zeros((2, 3), np.float32), generator))
    assert [step for step, _ in drawn] == ([0, 1, 2, 3, 4, 5] if chunk_size == 1 else [0, 3])
    episodes = {0: np.array([0, 0, 0, 1, 1, 1]), 1: np.zeros(6, int)}
    for slot, episode_index in episodes.items():
        actions = torch.as_tensor(np.stack([e[slot] for e in executed]))
        expected = demonstrated_previous_actions(actions, episode_index, 2).numpy()
        for step, previous in drawn:
            np.testing.assert_allclose(previous[slot], expected[step], rtol=0, atol=1e-6)


@pytest.mark.parametrize("method", _method_params())
def test_every_stochastic_head_keeps_the_choice_it_made_with_previous_actions_and_loses_it_without(method):
    """With a blank observation a one-step policy redraws its choice every step, so an episode of 8 steps almost
    never keeps one; reading its last action, it keeps the choice it made at the start, and still makes
    different choices in different episodes."""
    demos, episode_index = _keep_your_choice()
    steps = SLOW_TO_LEARN.get(method, 300)
    kept, choices = {}, {}
    for previous in (0, 1):
        policy = stochact.make_policy(method, BLANK, CHOICES, seed=0, previous_actions=previous, **SMALL)
        stochact.train(policy, demos, steps=steps, batch_size=64, progress=False, episode_index=episode_index)
        actor, generator = policy.actor(100), torch.Generator().manual_seed(1)
        acted = np.stack([actor.act(np.zeros((100, 3), np.float32), generator) for _ in range(STEPS)], axis=1)
        kept[previous] = float(np.mean((acted == acted[:, :1]).all(axis=1)))
        choices[previous] = len(np.unique(acted[:, 0]))
    assert kept[0] < 0.3 and kept[1] >= 0.9 and choices[1] >= 2, (kept, choices)


def test_a_policy_with_previous_actions_saves_and_loads_them(tmp_path):
    demos, episode_index = _keep_your_choice()
    policy = stochact.make_policy("autoregressive", BLANK, CHOICES, previous_actions=2, **SMALL)
    stochact.train(policy, demos, steps=3, progress=False, episode_index=episode_index)
    loaded = stochact.load_policy(policy.save(tmp_path / "run"))
    assert loaded.config.encoder.previous_actions == 2
    previous = np.random.default_rng(0).uniform(0, 2, (5, 4)).astype(np.float32)
    for one in (policy, loaded):
        one.eval()
    draws = [p.draw_chunks(np.zeros((5, 3), np.float32), torch.Generator().manual_seed(0), previous=previous)
             for p in (policy, loaded)]
    np.testing.assert_array_equal(*draws)


def test_a_streamed_dataset_trains_with_previous_actions_exactly_as_in_memory(tmp_path):
    from stochact.data.hdf5 import DemoWriter

    path = tmp_path / "choices.hdf5"
    demos, _ = _keep_your_choice()
    with DemoWriter(path, "previous/Unregistered-v0", {}, observation_space=BLANK, action_space=CHOICES) as writer:
        for episode in range(4):
            rows = slice(episode * STEPS, (episode + 1) * STEPS)
            writer.add_episode(list(demos.observations[rows]), demos.actions[rows], np.zeros(STEPS), seed=episode,
                               mode=None, success=True)
    weights = []
    for streaming in (False, True):
        data, info = load_training_data(path, streaming=streaming, use_env=False)
        policy = stochact.make_policy("independent", info.observation_space, info.action_space, seed=0,
                                      previous_actions=2, **SMALL)
        stochact.train(policy, data, steps=4, batch_size=6, progress=False, episode_index=info.episode_index(),
                       streaming=StreamingConfig(num_workers=0))
        weights.append(policy.state_dict())
    for name, value in weights[0].items():
        torch.testing.assert_close(weights[1][name], value, rtol=0, atol=0, msg=name)


@pytest.mark.parametrize(("options", "match"), [
    ({"previous_actions": -1}, "previous_actions must be a whole number"),
    ({"previous_actions": 1.5}, "previous_actions must be a whole number"),
    ({"previous_actions": 1, "n_obs_steps": 2}, "previous_actions=1 works with n_obs_steps=1"),
    ({"previous_actions": 1, "recurrent": "gru", "seq_length": 3}, "previous_actions=1 works with n_obs_steps=1"),
])
def test_bad_previous_actions_options_are_named(options, match):
    with pytest.raises(ValueError, match=match):
        EncoderConfig(**options)


def test_previous_actions_need_the_episode_boundaries_and_a_free_entry_name():
    demos, _ = _keep_your_choice()
    policy = stochact.make_policy("independent", BLANK, CHOICES, previous_actions=1, **SMALL)
    with pytest.raises(ValueError, match="previous_actions 1 needs the episode boundaries"):
        stochact.train(policy, demos, steps=1, progress=False)
    taken = spaces.Dict({"previous_actions": BLANK})
    with pytest.raises(ValueError, match="already has"):
        stochact.make_policy("independent", taken, CHOICES, previous_actions=1, **SMALL)

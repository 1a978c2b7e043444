"""Observation history (`n_obs_steps`): windows within episodes, in training (in memory and streamed), through the
actor, in checkpoints; and the delayed-cue task that only a policy with history solves."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.data.delayed_cue import delayed_cue
from stochact.data.hdf5 import DemoWriter
from stochact.data.streaming import StreamingConfig, StreamingDemonstrations, load_training_data
from stochact.model.encoders import EncoderConfig
from stochact.model.history import ObservationHistory, history_rows

SMALL = {"trunk_sizes": (32,), "feature_dim": 16}
IMAGE_OBS = spaces.Dict({"image": spaces.Box(0, 255, (8, 8, 3), np.uint8), "pos": spaces.Box(-1.0, 1.0, (2,), np.float32)})
ACTIONS = spaces.Box(-1.0, 1.0, (2,), np.float32)


def test_history_rows_stay_in_their_episode_and_repeat_its_first_observation():
    rows = history_rows(np.repeat([0, 1, 2], [4, 1, 3]), 3)
    np.testing.assert_array_equal(rows, [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3], [4, 4, 4],
                                         [5, 5, 5], [5, 5, 6], [5, 6, 7]])
    with pytest.raises(ValueError, match="together"):
        history_rows(np.array([0, 1, 0]), 2)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_n_obs_steps_below_one_or_not_whole_is_refused_naming_the_option(bad):
    with pytest.raises(ValueError, match="n_obs_steps"):
        EncoderConfig(n_obs_steps=bad)
    with pytest.raises(ValueError, match="n_obs_steps"):
        stochact.make_policy("independent", IMAGE_OBS, ACTIONS, n_obs_steps=bad)


def test_training_with_history_needs_the_episode_boundaries():
    task = delayed_cue(episodes=4)
    policy = stochact.make_policy("independent", task.observation_space, task.action_space, n_obs_steps=2, **SMALL)
    with pytest.raises(ValueError, match="n_obs_steps 2 needs the episode boundaries"):
        stochact.train(policy, task.demonstrations, steps=1, progress=False)


def test_observation_history_fills_a_fresh_slot_with_its_first_observation():
    history = ObservationHistory(3, 2)
    first = history.push({"x": np.array([[1.0], [10.0]])})["x"]
    np.testing.assert_array_equal(first[:, :, 0], [[1, 1, 1], [10, 10, 10]])
    history.push({"x": np.array([[2.0], [20.0]])})
    history.reset(1)
    third = history.push({"x": np.array([[3.0], [30.0]])})["x"]
    np.testing.assert_array_equal(third[:, :, 0], [[1, 2, 3], [30, 30, 30]])


def test_the_actor_reads_each_slots_own_window_as_sample_does():
    """Stepping an actor equals sampling the windows by hand: oldest first, reset slots padded with their first."""
    task = delayed_cue(episodes=4)
    policy = stochact.make_policy("independent", task.observation_space, task.action_space, n_obs_steps=3, **SMALL)
    stochact.train(policy, task.demonstrations, steps=2, progress=False, episode_index=task.episode_index)
    frames = np.random.default_rng(0).uniform(-1, 1, (4, 2, 2)).astype(np.float32)  # (T, slots, obs)
    actor = policy.actor(2)
    for t in range(3):
        actor.act(frames[t], torch.Generator().manual_seed(t))
    actor.reset(0)
    acted = actor.act(frames[3], torch.Generator().manual_seed(9))
    windows = np.stack([np.repeat(frames[3, 0][None], 3, axis=0), frames[1:4, 1]])  # (slots, H, obs)
    np.testing.assert_array_equal(acted, policy.sample(windows, torch.Generator().manual_seed(9)))
    # A batch without the history axis is each episode's first step.
    np.testing.assert_array_equal(policy.sample(frames[0], torch.Generator().manual_seed(1)),
                                  policy.sample(np.repeat(frames[0][:, None], 3, axis=1), torch.Generator().manual_seed(1)))


def test_the_delayed_cue_needs_history():
    """A one-observation policy answers the cue at chance; one that reads back to it answers every episode."""
    task = delayed_cue(seed=0, delay=3, episodes=200)
    rates = {}
    for steps in (1, 4):
        policy = stochact.make_policy("joint", task.observation_space, task.action_space, seed=0, n_obs_steps=steps, **SMALL)
        stochact.train(policy, task.demonstrations, steps=300, batch_size=64, progress=False, episode_index=task.episode_index)
        rates[steps] = task.success_rate(policy, episodes=200, seed=1)
    assert rates[1] < 0.7 and rates[4] >= 0.95, rates


def _image_dataset(path):
    rng = np.random.default_rng(0)
    with DemoWriter(path, "history/Unregistered-v0", {}, observation_space=IMAGE_OBS, action_space=ACTIONS) as writer:
        for i, steps in enumerate((5, 1, 4)):
            IMAGE_OBS.seed(i)
            observations = [IMAGE_OBS.sample() for _ in range(steps)]
            actions = rng.uniform(-1, 1, (steps, 2)).astype(np.float32)
            writer.add_episode(observations, actions, np.zeros(steps), seed=i, mode=None, success=True)


def test_a_streamed_image_dataset_trains_with_history_exactly_as_in_memory(tmp_path):
    path = tmp_path / "images.hdf5"
    _image_dataset(path)
    weights = []
    for streaming in (False, True):
        demos, info = load_training_data(path, streaming=streaming, use_env=False)
        policy = stochact.make_policy("independent", info.observation_space, info.action_space, seed=0, n_obs_steps=3,
                                      random_shift=1, image_features=8, cnn_channels=(4, 4), **SMALL)
        stochact.train(policy, demos, steps=4, batch_size=6, progress=False, episode_index=info.episode_index(),
                       streaming=StreamingConfig(num_workers=0))
        weights.append(policy.state_dict())
    assert isinstance(demos, StreamingDemonstrations)
    for name, value in weights[0].items():
        torch.testing.assert_close(weights[1][name], value, rtol=0, atol=0, msg=name)


def test_a_history_policy_saves_and_loads_its_window(tmp_path):
    task = delayed_cue(episodes=6)
    policy = stochact.make_policy("variational", task.observation_space, task.action_space, n_obs_steps=2, **SMALL)
    stochact.train(policy, task.demonstrations, steps=3, progress=False, episode_index=task.episode_index)
    loaded = stochact.load_policy(policy.save(tmp_path / "run"))
    assert loaded.n_obs_steps == 2
    windows = np.random.default_rng(0).uniform(-1, 1, (5, 2, 2)).astype(np.float32)
    np.testing.assert_array_equal(loaded.sample(windows, torch.Generator().manual_seed(0)),
                                  policy.sample(windows, torch.Generator().manual_seed(0)))


def test_an_episode_latent_keeps_one_style_per_episode_and_a_fresh_one_after_reset():
    """Each demonstration drives at one of three speeds with a blank observation; with z kept per episode the
    actor keeps a speed, with z redrawn every step it hops between them."""
    rng = np.random.default_rng(0)
    episodes, steps = 40, 10
    speeds = np.repeat(rng.choice([0.2, 0.5, 0.8], size=episodes), steps)
    demos = stochact.Demonstrations(np.zeros((episodes * steps, 3), np.float32),
                                    (speeds[:, None] + rng.normal(0, 0.01, (episodes * steps, 2))).astype(np.float32))
    observation, action = spaces.Box(-1, 1, (3,), np.float32), spaces.Box(0, 1, (2,), np.float32)
    spread = {}
    for resample in ("step", "episode"):
        policy = stochact.make_policy("variational", observation, action, seed=0, latent_resample=resample,
                                      continuous="values", **SMALL)
        stochact.train(policy, demos, steps=200, batch_size=64, progress=False,
                       episode_index=np.repeat(np.arange(episodes), steps))
        actor, generator = policy.actor(20), torch.Generator().manual_seed(0)
        acted = np.stack([actor.act(np.zeros((20, 3), np.float32), generator) for _ in range(steps)], axis=1)
        spread[resample] = float(acted[..., 0].std(axis=1).mean())  # within an episode, mean over slots
        if resample == "episode":
            first_latents = [latent.clone() for latent in actor._latents]
            for slot in range(20):
                actor.reset(slot)
            actor.act(np.zeros((20, 3), np.float32), generator)
            assert any(not torch.equal(a, b) for a, b in zip(first_latents, actor._latents))
    assert spread["episode"] < 0.5 * spread["step"], spread


def test_latent_resample_is_checked():
    with pytest.raises(ValueError, match="latent_resample"):
        stochact.make_policy("variational", IMAGE_OBS, ACTIONS, latent_resample="chunk")

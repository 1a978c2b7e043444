"""Recurrent context (`recurrent="gru"`): every head solves the delayed cue with it, the actor's carried states
match the training windows and restart at episode starts, checkpoints keep it, bad options are refused."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.data.delayed_cue import delayed_cue
from stochact.model.encoders import EncoderConfig
from stochact.model.history import check_windows
from stochact.model.recurrent import CarriedContext

SMALL = {"trunk_sizes": (32,), "feature_dim": 16, "recurrent_hidden": 16}
IMAGE_OBS = spaces.Dict({"image": spaces.Box(0, 255, (8, 8, 3), np.uint8), "pos": spaces.Box(-1.0, 1.0, (2,), np.float32)})
ACTIONS = spaces.Box(-1.0, 1.0, (2,), np.float32)
SLOW_TO_LEARN = {"gan": 800, "wgan": 800, "diffusion": 800}
"""Training steps of the heads that need more than 300 to learn the cue (the adversarial ones, diffusion)."""


def _method_params():
    for method in stochact.methods():
        marks = [pytest.mark.slow] if method in SLOW_TO_LEARN else []
        yield pytest.param(method, id=method, marks=marks)


@pytest.mark.parametrize("method", _method_params())
def test_every_head_answers_the_delayed_cue_with_a_gru_and_at_chance_without(method):
    """At the answer step every episode looks the same, so a one-observation policy is right half the time at
    best; the GRU over the episode's 4 steps reads the cue back."""
    task = delayed_cue(seed=0, delay=3, episodes=200)
    steps = SLOW_TO_LEARN.get(method, 300)
    rates = {}
    for options in ({}, {"recurrent": "gru", "seq_length": 4}):
        policy = stochact.make_policy(method, task.observation_space, task.action_space, seed=0, **options, **SMALL)
        stochact.train(policy, task.demonstrations, steps=steps, batch_size=64, progress=False,
                       episode_index=task.episode_index)
        rates[bool(options)] = task.success_rate(policy, episodes=200, seed=1)
    assert rates[False] < 0.7 and rates[True] >= 0.95, rates


def _trained(method="independent", seq_length=3, observation_space=None, **options):
    task = delayed_cue(episodes=6)
    policy = stochact.make_policy(method, observation_space or task.observation_space, task.action_space, seed=0,
                                  recurrent="gru", seq_length=seq_length, **options, **SMALL)
    if observation_space is None:
        stochact.train(policy, task.demonstrations, steps=3, progress=False, episode_index=task.episode_index)
    return policy


def _features(context: CarriedContext, policy, frames: np.ndarray) -> torch.Tensor:
    return context.features(policy.frame_tensors(frames))


def test_carried_states_give_the_window_encoders_features_and_restart_at_an_episode_start():
    """Step t's carried features equal the encoder's on the window of the last T observations (padded with the
    episode's first); a reset slot starts over as on a fresh episode, the other slot carries on."""
    policy = _trained(seq_length=3)
    frames = np.random.default_rng(0).uniform(-1, 1, (7, 2, 2)).astype(np.float32)  # (steps, slots, obs)
    context = CarriedContext(policy.encoder, 2)
    windows = np.stack([frames[np.maximum(np.arange(t - 2, t + 1), 0)] for t in range(7)])  # (steps, T, slots, obs)
    for t in range(5):
        carried = _features(context, policy, frames[t])
        expected = policy.encoder(policy.observation_tensors(windows[t].swapaxes(0, 1)))
        torch.testing.assert_close(carried, expected, rtol=1e-5, atol=1e-5)
    context.reset(0)
    carried = _features(context, policy, frames[5])
    restarted = np.repeat(frames[5, 0][None], 3, axis=0)  # slot 0's new episode: its first observation, padded
    expected = policy.encoder(policy.observation_tensors(np.stack([restarted, frames[3:6, 1]])))
    torch.testing.assert_close(carried, expected, rtol=1e-5, atol=1e-5)
    carried_on = CarriedContext(policy.encoder, 2)  # the same steps without the reset: slot 0 keeps its past
    for t in range(6):
        kept = _features(carried_on, policy, frames[t])
    assert not torch.allclose(kept[0], carried[0], atol=1e-4)
    torch.testing.assert_close(kept[1], carried[1], rtol=0, atol=0)


def test_the_actor_acts_as_sample_on_windows_and_sample_takes_single_observations_as_first_steps():
    policy = _trained("deterministic", seq_length=3)
    frames = np.random.default_rng(1).uniform(-1, 1, (4, 2, 2)).astype(np.float32)
    actor = policy.actor(2)
    acted = [actor.act(frames[t]) for t in range(4)]
    np.testing.assert_array_equal(acted[0], policy.sample(frames[0]))  # a single observation: an episode's first step
    windows = frames[1:4].swapaxes(0, 1)  # (slots, T, obs), the last three steps
    np.testing.assert_array_equal(acted[3], policy.sample(windows))
    assert policy.sample(frames[0, 0]).shape == ()  # one unbatched observation, one action


def test_the_variational_heads_episode_latent_rides_on_the_carried_features():
    policy = _trained("variational", seq_length=2, latent_resample="episode")
    actor, generator = policy.actor(3), torch.Generator().manual_seed(0)
    for _ in range(3):
        action = actor.act(np.zeros((3, 2), np.float32), generator)
    assert action.shape == (3,) and all(latent is not None for latent in actor._latents)


def test_images_go_through_the_cnn_once_per_step_and_the_gru_reads_them():
    policy = _trained(seq_length=2, observation_space=IMAGE_OBS, image_features=8, cnn_channels=(4, 4))
    IMAGE_OBS.seed(0)
    observations = [IMAGE_OBS.sample() for _ in range(2)]
    batch = {key: np.stack([o[key] for o in observations]) for key in observations[0]}
    actor = policy.actor(2)
    assert actor.act(batch).shape == (2,) and policy.sample(batch).shape == (2,)


def test_a_recurrent_policy_saves_and_loads_its_gru(tmp_path):
    policy = _trained("joint", seq_length=3)
    loaded = stochact.load_policy(policy.save(tmp_path / "run"))
    assert (loaded.encoder.config.recurrent, loaded.encoder.config.seq_length, loaded.n_obs_steps) == ("gru", 3, 3)
    for name, value in policy.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], value, rtol=0, atol=0, msg=name)
    frames = np.random.default_rng(2).uniform(-1, 1, (5, 4, 2)).astype(np.float32)
    actors = [policy.actor(4), loaded.actor(4)]
    for t in range(5):
        acted = [actor.act(frames[t], torch.Generator().manual_seed(t)) for actor in actors]
        np.testing.assert_array_equal(acted[0], acted[1])


def test_seq_length_one_reads_the_current_observation_through_the_gru():
    task = delayed_cue(episodes=4)
    policy = stochact.make_policy("independent", task.observation_space, task.action_space, recurrent="gru", seq_length=1, **SMALL)
    stochact.train(policy, task.demonstrations, steps=2, progress=False, episode_index=task.episode_index)
    assert policy.n_obs_steps == 1 and policy.actor(2).act(np.zeros((2, 2), np.float32)).shape == (2,)


@pytest.mark.parametrize(("options", "match"), [
    ({"recurrent": "gru", "seq_length": 0}, "seq_length must be a whole number >= 1"),
    ({"recurrent": "gru", "seq_length": 2.5}, "seq_length"),
    ({"seq_length": 4}, "seq_length=4 needs recurrent='gru'"),
    ({"recurrent": "lstm"}, "recurrent must be 'gru' or None"),
    ({"recurrent": "gru", "seq_length": 4, "n_obs_steps": 3}, "n_obs_steps=3 and seq_length=4 disagree"),
    ({"recurrent": "gru", "recurrent_hidden": 0}, "recurrent_hidden"),
])
def test_bad_recurrent_options_are_refused_naming_the_option(options, match):
    with pytest.raises(ValueError, match=match):
        EncoderConfig(**options)
    with pytest.raises(ValueError, match=match.split("=")[0].split(" ")[0]):
        stochact.make_policy("independent", IMAGE_OBS, ACTIONS, **options)


def test_the_default_seq_length_is_bc_rnns_horizon_and_sets_the_window():
    config = EncoderConfig(recurrent="gru")
    assert (config.seq_length, config.n_obs_steps) == (10, 10)
    assert EncoderConfig(recurrent="gru", seq_length=4, n_obs_steps=4).n_obs_steps == 4  # as a checkpoint saves it


def test_the_training_windows_must_fit_the_shortest_episode_and_need_boundaries():
    config = EncoderConfig(recurrent="gru", seq_length=4)
    check_windows(config, np.repeat([0, 1], [4, 6]))  # fits
    with pytest.raises(ValueError, match=r"seq_length 4 \(recurrent='gru'\) is longer than the shortest episode \(3 steps\)"):
        check_windows(config, np.repeat([0, 1, 2], [5, 3, 6]))
    with pytest.raises(ValueError, match=r"seq_length 4 \(recurrent='gru'\) needs the episode boundaries"):
        check_windows(config, None)
    with pytest.raises(ValueError, match="n_obs_steps 3 needs the episode boundaries"):
        check_windows(EncoderConfig(n_obs_steps=3), None)
    check_windows(EncoderConfig(n_obs_steps=30), np.repeat([0, 1], [4, 6]))  # history pads; no length rule
    check_windows(EncoderConfig(), None)


def test_training_refuses_short_episodes_and_data_without_boundaries_naming_seq_length():
    task = delayed_cue(episodes=4)  # episodes of 4 steps
    policy = stochact.make_policy("independent", task.observation_space, task.action_space, recurrent="gru", seq_length=5, **SMALL)
    with pytest.raises(ValueError, match=r"seq_length 5 \(recurrent='gru'\) is longer than the shortest episode \(4 steps\)"):
        stochact.train(policy, task.demonstrations, steps=1, progress=False, episode_index=task.episode_index)
    with pytest.raises(ValueError, match=r"seq_length 5 \(recurrent='gru'\) needs the episode boundaries"):
        stochact.train(policy, task.demonstrations, steps=1, progress=False)

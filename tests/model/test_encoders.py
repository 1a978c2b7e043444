"""The observation encoder: what it feeds the trunk for goal-conditioned observations, and the image CNNs with
their random-shift augmentation."""

import copy

import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch.nn import functional as F

import stochact
from stochact.model.encoders import CNN_LAYOUTS, EncoderConfig, ImageEncoder, SpatialSoftmax, random_shift

GOAL = spaces.Box(-np.inf, np.inf, (3,), np.float64)
GOAL_ENV = spaces.Dict({"achieved_goal": GOAL, "desired_goal": GOAL, "observation": spaces.Box(-np.inf, np.inf, (5,), np.float64)})
ACTIONS = spaces.Box(-1.0, 1.0, (4,), np.float32)
SMALL = {"hidden_sizes": (16,), "trunk_sizes": (16,), "feature_dim": 8}


def goal_observations(n, seed=0):
    rng = np.random.default_rng(seed)
    return {key: rng.normal(size=(n, *space.shape)) for key, space in GOAL_ENV.spaces.items()}


def test_goal_env_observations_also_feed_the_distance_to_go():
    policy = stochact.make_policy("deterministic", GOAL_ENV, ACTIONS, **SMALL)
    obs = goal_observations(6)
    vectors = policy.encoder.vectors(policy.observation_tensors(obs))
    assert vectors.shape == (6, 3 + 3 + 5 + 3)
    np.testing.assert_allclose(vectors[:, -3:].numpy(), obs["desired_goal"] - obs["achieved_goal"], rtol=1e-6)


def test_goal_difference_can_be_turned_off():
    policy = stochact.make_policy("deterministic", GOAL_ENV, ACTIONS, goal_difference=False, **SMALL)
    assert policy.encoder.vectors(policy.observation_tensors(goal_observations(2))).shape == (2, 11)


def test_ignored_entries_never_reach_the_policy_and_survive_a_checkpoint(tmp_path):
    policy = stochact.make_policy("autoregressive", GOAL_ENV, ACTIONS, ignore=["observation[1:3]", "achieved_goal"], **SMALL)
    obs = goal_observations(6)
    vectors = policy.encoder.vectors(policy.observation_tensors(obs)).numpy()
    kept = np.concatenate([obs["desired_goal"], obs["observation"][:, [0, 3, 4]], obs["desired_goal"] - obs["achieved_goal"]], 1)
    np.testing.assert_allclose(vectors, kept, rtol=1e-6)  # the goal difference still uses the ignored achieved goal

    demos = stochact.Demonstrations(goal_observations(32), np.random.default_rng(1).uniform(-1, 1, (32, 4)).astype(np.float32))
    stochact.train(policy, demos, steps=5, progress=False)
    loaded = stochact.load_policy(policy.save(tmp_path / "ckpt"))
    changed = copy.deepcopy(obs)
    changed["observation"][:, 1:3] += 100.0
    draws = [p.sample(o, generator=torch.Generator().manual_seed(0)) for p, o in [(policy, obs), (loaded, obs), (loaded, changed)]]
    np.testing.assert_array_equal(draws[0], draws[1])
    np.testing.assert_array_equal(draws[1], draws[2])


@pytest.mark.parametrize(
    "ignore, message",
    [
        (["observation[1:2"], "is not 'key', 'key\\[start:stop\\]'"),
        (["velocity"], "no vector observation entry 'velocity' \\(vector entries: achieved_goal, desired_goal, observation\\)"),
        (["observation[7:9]"], "selects nothing of 'observation''s 5 values"),
    ],
)
def test_a_bad_ignore_entry_is_named(ignore, message):
    with pytest.raises(ValueError, match=message):
        stochact.make_policy("deterministic", GOAL_ENV, ACTIONS, ignore=ignore, **SMALL)


def test_a_plain_box_observation_ignores_by_slice():
    policy = stochact.make_policy("deterministic", spaces.Box(-1, 1, (6,)), ACTIONS, ignore=["[-2:]"], **SMALL)
    assert policy.encoder.obs_mean.shape == (4,)


@pytest.mark.parametrize(
    "space, width",
    [
        (spaces.Dict({"desired_goal": GOAL, "observation": spaces.Box(-1, 1, (5,))}), 8),
        (spaces.Dict({"desired_goal": GOAL, "achieved_goal": spaces.Box(-1, 1, (2,))}), 5),
        (spaces.Box(-1, 1, (6,)), 6),
    ],
    ids=["no achieved goal", "different shapes", "plain vector"],
)
def test_other_observations_get_no_goal_difference(space, width):
    policy = stochact.make_policy("deterministic", space, ACTIONS, **SMALL)
    assert policy.encoder.obs_mean.shape == (width,)


def test_a_saved_goal_policy_reloads_with_the_same_inputs(tmp_path):
    policy = stochact.make_policy("autoregressive", GOAL_ENV, ACTIONS, **SMALL)
    demos = stochact.Demonstrations(goal_observations(32), np.random.default_rng(1).uniform(-1, 1, (32, 4)).astype(np.float32))
    stochact.train(policy, demos, steps=5, progress=False)
    loaded = stochact.load_policy(policy.save(tmp_path / "ckpt"))
    obs = goal_observations(4, seed=2)
    np.testing.assert_array_equal(
        policy.sample(obs, generator=torch.Generator().manual_seed(0)),
        loaded.sample(obs, generator=torch.Generator().manual_seed(0)),
    )


ARM_IMAGE = spaces.Dict({"image": spaces.Box(0, 255, (150, 150, 3), np.uint8), "ee_pos": spaces.Box(-1, 1, (3,), np.float32)})
ARM_ACTIONS = spaces.MultiDiscrete([3, 3, 3, 2])


def images(n, size=150, seed=0):
    return torch.as_tensor(np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8))


@pytest.mark.parametrize("cnn, layers, spatial", [("compact", 3, 10), ("stride2", 4, 10)])
def test_each_cnn_takes_uint8_150x150_images_to_its_features(cnn, layers, spatial):
    encoder = ImageEncoder((150, 150, 3), EncoderConfig(cnn=cnn, image_features=24))
    convs = [m for m in encoder.conv if isinstance(m, torch.nn.Conv2d)]
    assert [c.out_channels for c in convs] == list(CNN_LAYOUTS[cnn].channels) and len(convs) == layers
    assert encoder.project.in_features == convs[-1].out_channels * spatial * spatial
    features = encoder(images(2))
    assert features.shape == (2, 24) and features.dtype == torch.float32


def test_cnn_channels_set_the_number_and_width_of_layers_and_a_bad_cnn_is_named():
    encoder = ImageEncoder((150, 150, 3), EncoderConfig(cnn="compact", cnn_channels=(4, 6)))
    assert [m.out_channels for m in encoder.conv if isinstance(m, torch.nn.Conv2d)] == [4, 6]
    with pytest.raises(ValueError, match="cnn must be one of.*'resnet'"):
        EncoderConfig(cnn="resnet")


def test_spatial_softmax_reads_each_keypoint_off_where_its_map_peaks():
    pool = SpatialSoftmax(height=5, width=7)
    maps = torch.zeros(2, 3, 5, 7)
    peaks = [[(0, 0), (4, 6), (2, 3)], [(1, 5), (3, 1), (0, 6)]]  # (row, col) per image and keypoint
    for b, image_peaks in enumerate(peaks):
        for k, (row, col) in enumerate(image_peaks):
            maps[b, k, row, col] = 50.0
    expected = torch.tensor([[[-1 + col / 3, -1 + row / 2] for row, col in image_peaks] for image_peaks in peaks])
    torch.testing.assert_close(pool(maps), expected.flatten(1), atol=1e-4, rtol=0)
    assert torch.allclose(pool(torch.zeros(1, 1, 5, 7)), torch.zeros(1, 2), atol=1e-6), "a flat map: the centre"


def test_spatial_softmax_pooling_keeps_the_first_convs_resolution_and_feeds_two_numbers_per_keypoint():
    encoder = ImageEncoder((64, 64, 3), EncoderConfig(image_pooling="spatial_softmax", keypoints=12, image_features=24))
    convs = [m for m in encoder.conv if isinstance(m, torch.nn.Conv2d)]
    assert [c.stride for c in convs] == [(4, 4), (1, 1), (1, 1), (1, 1)] and convs[-1].out_channels == 12
    assert encoder.project.in_features == 24
    features = encoder(images(3, size=64))
    assert features.shape == (3, 24)
    features.sum().backward()
    assert encoder.pool.log_temperature.grad is not None and convs[0].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="image_pooling must be 'flatten' or 'spatial_softmax', got 'mean'"):
        EncoderConfig(image_pooling="mean")
    with pytest.raises(ValueError, match="keypoints must be >= 1"):
        EncoderConfig(keypoints=0)


def test_the_compact_cnn_is_the_default_and_much_smaller():
    compact, stride2 = (ImageEncoder((150, 150, 3), EncoderConfig(cnn=cnn)) for cnn in ("compact", "stride2"))
    assert EncoderConfig().cnn == "compact"
    assert sum(p.numel() for p in compact.parameters()) < sum(p.numel() for p in stride2.parameters()) / 1.5


def per_image_crops(image, pad):
    """Every crop of a replicate-padded (H, W, C) image, the DrQ definition: {(dy, dx): crop}."""
    height, width, _ = image.shape
    padded = F.pad(image.permute(2, 0, 1)[None].float(), (pad,) * 4, mode="replicate")[0].permute(1, 2, 0)
    return {(dy, dx): padded[dy : dy + height, dx : dx + width] for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)}


def test_batch_random_shift_is_a_per_image_crop_of_the_padded_image_with_uniform_offsets():
    pad, n = 2, 1000
    image = torch.arange(8 * 9 * 2).reshape(8, 9, 2)  # distinct pixels: each crop tells its offset
    shifted = random_shift(image.expand(n, -1, -1, -1), pad, torch.Generator().manual_seed(0))
    assert shifted.shape == (n, 8, 9, 2) and shifted.dtype == image.dtype
    crops = per_image_crops(image, pad)
    candidates = torch.stack(list(crops.values()))  # (offsets, H, W, C)
    matches = (shifted[:, None].float() == candidates[None]).flatten(2).all(dim=2)  # (n, offsets)
    assert (matches.sum(dim=1) == 1).all(), "each shifted image is exactly one crop within the padding"
    counts = matches.sum(dim=0)
    assert counts.sum() == n and counts.min() > n / len(crops) / 2 and counts.max() < 2 * n / len(crops)


def test_batch_random_shift_draws_an_offset_per_image_and_keeps_uint8():
    batch = images(16, size=20)
    shifted = random_shift(batch, 3, torch.Generator().manual_seed(1))
    assert shifted.dtype == torch.uint8
    assert not torch.equal(shifted, batch)
    assert torch.equal(random_shift(batch, 0), batch)


def test_channels_last_convs_give_the_contiguous_outputs():
    encoder = ImageEncoder((150, 150, 3), EncoderConfig())
    assert encoder.conv[0].weight.is_contiguous(memory_format=torch.channels_last)
    contiguous = copy.deepcopy(encoder)
    contiguous.conv.to(memory_format=torch.contiguous_format)
    assert contiguous.conv[0].weight.is_contiguous()
    batch = images(3)
    x = batch.permute(0, 3, 1, 2).float() / 255.0 - 0.5
    torch.testing.assert_close(encoder.conv(x), contiguous.conv(x.contiguous()), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(encoder(batch), F.relu(contiguous.project(contiguous.conv(x.contiguous()).flatten(1))), atol=1e-5, rtol=1e-4)


def image_demos(n=32, seed=0):
    rng = np.random.default_rng(seed)
    obs = {"image": rng.integers(0, 256, (n, 150, 150, 3), dtype=np.uint8), "ee_pos": rng.uniform(-1, 1, (n, 3)).astype(np.float32)}
    return stochact.Demonstrations(obs, rng.integers(0, ARM_ACTIONS.nvec, (n, 4)))


@pytest.mark.parametrize("cnn, pooling", [("compact", "flatten"), ("stride2", "flatten"), ("compact", "spatial_softmax")])
def test_an_image_policy_round_trips_through_a_checkpoint(cnn, pooling, tmp_path):
    policy = stochact.make_policy("autoregressive", ARM_IMAGE, ARM_ACTIONS, cnn=cnn, image_pooling=pooling, random_shift=4, **SMALL)
    stochact.train(policy, image_demos(), steps=3, batch_size=8, progress=False)
    loaded = stochact.load_policy(policy.save(tmp_path / "ckpt"))
    assert (loaded.config.encoder.cnn, loaded.config.encoder.image_pooling) == (cnn, pooling)
    obs = image_demos(4, seed=1).observations
    actions = np.zeros((4, 4), dtype=np.int64)
    np.testing.assert_allclose(policy.log_prob(obs, actions), loaded.log_prob(obs, actions), rtol=1e-6)

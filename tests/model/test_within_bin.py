"""Smooth binned dimensions keep the position inside their bin; few-valued ones stay exact bins, as before."""

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.model.action_bins import ActionBins, ActionConfig
from stochact.model.heads.distributions import sample_within_bin, within_bin_log_prob
from stochact.model.spaces import ActionSpec

SMALL = {"hidden_sizes": (32,), "trunk_sizes": (32,), "feature_dim": 16}
OBS = spaces.Box(-5.0, 5.0, (3,), np.float32)
ACTIONS = spaces.Box(-1.0, 1.0, (2,), np.float32)


def demos(smooth: bool, n: int = 600, seed: int = 0) -> stochact.Demonstrations:
    """Dimension 0 a smooth function of the observation (or on 5 keys), dimension 1 always on two values."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    first = np.tanh(obs[:, 0]) if smooth else rng.choice([-1.0, -0.3, 0.0, 0.3, 1.0], n)
    return stochact.Demonstrations(obs, np.stack([first, rng.choice([-1.0, 1.0], n)], 1).astype(np.float32))


def test_smooth_values_round_trip_through_their_bin_position():
    """With within_bin="learned" a smooth dimension keeps the position inside its bin."""
    values = np.random.default_rng(1).normal(0.0, 0.3, size=(2000, 1)).clip(-1, 1).astype(np.float32)
    space = ActionSpec(spaces.Box(-1, 1, (1,), np.float32))
    learned = ActionBins(space, ActionConfig(within_bin="learned"), use_bins=True)
    median = ActionBins(space, ActionConfig(), use_bins=True)  # the default: each bin decodes to its median
    for bins in (learned, median):
        bins.fit(torch.as_tensor(values))
    coordinates = learned.encode(torch.as_tensor(values))
    np.testing.assert_array_equal(coordinates.floor().numpy(), median.encode(torch.as_tensor(values)).numpy())
    np.testing.assert_allclose(learned.decode(coordinates).numpy(), values, atol=1e-4)
    assert np.abs(median.decode(median.encode(torch.as_tensor(values))).numpy() - values).max() > 1e-3
    assert learned.smooth == [0] and "position inside" in learned.describe()
    # A whole-number coordinate (what a head that ignores the position draws) still decodes to the bin's median.
    np.testing.assert_array_equal(learned.decode(coordinates.floor()).numpy(), median.decode(coordinates.floor()).numpy())


def test_within_bin_settings_are_checked():
    with pytest.raises(ValueError, match="within_bin must be"):
        ActionConfig(within_bin="mean")
    with pytest.raises(ValueError, match="choose one"):
        ActionConfig(within_bin="learned", bin_offsets=True)


def test_the_per_bin_gaussian_peaks_at_its_mean_and_draws_inside_the_bin():
    params = torch.zeros(1, 8)  # 4 bins: means 0 (the bin's centre), log stds 0
    params[0, 2], params[0, 6] = 0.3, -3.0  # bin 2: mean 0.8, narrow
    targets = torch.tensor([2.8, 2.5, 2.95])
    log_p = within_bin_log_prob(params.expand(3, -1), targets, min_std=0.01)
    assert log_p[0] > log_p[1] and log_p[0] > log_p[2]
    index = torch.tensor([2, 2])
    draws = sample_within_bin(params.expand(2, -1), index, torch.tensor([0.0, 100.0]), min_std=0.01)
    assert draws[0].item() == pytest.approx(2.8) and 2 < draws[1].item() < 3


@pytest.mark.parametrize("method", ["independent", "autoregressive"])
def test_few_valued_actions_are_bit_identical_to_plain_bins(method):
    data = demos(smooth=False)
    samples = []
    for within in ("learned", "median"):
        policy = stochact.make_policy(method, OBS, ACTIONS, seed=0, demonstrations=data, within_bin=within, **SMALL)
        assert policy.head.config.within_bin_dims == ()
        stochact.train(policy, data, steps=30, progress=False)
        samples.append(policy.sample(data.observations[:64], generator=torch.Generator().manual_seed(0)))
        state = {k: v.clone() for k, v in policy.state_dict().items()}
        samples.append(state)
    np.testing.assert_array_equal(samples[0], samples[2])
    assert samples[1].keys() == samples[3].keys()
    assert all(torch.equal(samples[1][k], samples[3][k]) for k in samples[1])


def test_smooth_dimensions_stay_plain_bins_by_default():
    policy = stochact.make_policy("autoregressive", OBS, ACTIONS, seed=0, **SMALL)
    data = demos(smooth=True)
    stochact.train(policy, data, steps=20, progress=False)
    assert policy.head.config.within_bin_dims == () and "position inside" not in policy.action_bins.describe()
    draws = policy.sample(data.observations[:100], generator=torch.Generator().manual_seed(0))
    assert np.isin(draws[:, 0], policy.action_bins.values[0].numpy()).all()


@pytest.mark.parametrize("method", ["independent", "autoregressive"])
def test_smooth_dimensions_are_drawn_inside_their_bins_and_saved(method, tmp_path):
    data = demos(smooth=True)
    with pytest.raises(ValueError, match="only the demonstrations show"):
        stochact.make_policy(method, OBS, ACTIONS, within_bin="learned", **SMALL)
    policy = stochact.make_policy(method, OBS, ACTIONS, seed=0, demonstrations=data, within_bin="learned", **SMALL)
    assert policy.head.config.within_bin_dims == (0,)  # the smooth dimension only; the two-valued one stays exact
    settled = policy.config
    stochact.train(policy, data, steps=200, progress=False)
    assert policy.config == settled
    draws = policy.sample(data.observations[:200], generator=torch.Generator().manual_seed(0))
    assert set(np.unique(draws[:, 1])) <= {-1.0, 1.0}
    medians = policy.action_bins.values[0].numpy()
    assert np.isin(draws[:, 0], medians).mean() < 0.05  # not quantised to the bins' medians
    policy.save(tmp_path / "policy")
    loaded = stochact.load_policy(tmp_path / "policy")
    assert loaded.head.config.within_bin_dims == (0,)
    again = loaded.sample(data.observations[:200], generator=torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(draws, again)


def test_the_variational_head_keeps_plain_bins_on_smooth_actions():
    policy = stochact.make_policy("variational", OBS, ACTIONS, seed=0, within_bin="learned", **SMALL)
    stochact.train(policy, demos(smooth=True), steps=20, progress=False)
    assert not any("within" in name for name in policy.state_dict())

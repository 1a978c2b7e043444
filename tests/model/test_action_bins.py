"""Binned continuous actions: exact on few-valued data, fine on smooth data, carried by checkpoints."""

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.model.action_bins import ActionBins, ActionConfig
from stochact.model.spaces import ActionSpec

KEYS = np.array([-1.0, -0.3, 0.0, 0.3, 1.0], np.float32)
SMALL = {"hidden_sizes": (32,), "trunk_sizes": (32,), "feature_dim": 16}


def fitted_bins(values: np.ndarray, space: spaces.Box, **config) -> ActionBins:
    bins = ActionBins(ActionSpec(space), ActionConfig(**config), use_bins=True)
    bins.fit(torch.as_tensor(values))
    return bins


def test_a_few_valued_dimension_round_trips_exactly():
    rng = np.random.default_rng(0)
    values = rng.choice(KEYS, size=(500, 2)).astype(np.float32)
    values[:, 1] = 0.5  # a dimension with a single value
    bins = fitted_bins(values, spaces.Box(-1, 1, (2,), np.float32))
    decoded = bins.decode(bins.encode(torch.as_tensor(values)))
    np.testing.assert_array_equal(decoded.numpy(), values)
    assert bins.head_spec.all_categorical and [d.size for d in bins.head_spec.dims] == [32, 32]


@pytest.mark.parametrize("edges", ["quantile", "uniform"])
def test_smooth_values_are_quantised_within_their_bin(edges):
    values = np.random.default_rng(1).normal(0.0, 0.3, size=(2000, 1)).clip(-1, 1).astype(np.float32)
    bins = fitted_bins(values, spaces.Box(-1, 1, (1,), np.float32), bin_edges=edges)
    index = bins.encode(torch.as_tensor(values)).long()[:, 0]
    lower, upper = bins.edges[0, index], bins.edges[0, index + 1]
    decoded = bins.decode(bins.encode(torch.as_tensor(values)))[:, 0]
    assert torch.all((decoded >= lower - 1e-6) & (decoded <= upper + 1e-6))
    assert torch.all(bins.edges[0, 1:] >= bins.edges[0, :-1])
    if edges == "quantile":  # equal mass: no bin holds more than a few times its share
        assert np.bincount(index.numpy(), minlength=32).max() <= 3 * len(values) / 32


def test_offsets_recover_the_value():
    values = np.random.default_rng(2).uniform(-1, 1, size=(1000, 1)).astype(np.float32)
    bins = fitted_bins(values, spaces.Box(-1, 1, (1,), np.float32), bin_offsets=True)
    head = bins.encode(torch.as_tensor(values))
    assert head.shape == (1000, 2) and [d.kind for d in bins.head_spec.dims] == ["categorical", "continuous"]
    np.testing.assert_allclose(bins.decode(head).numpy(), values, atol=1e-5)


def test_infinite_bounds_need_data_and_say_which_dimension():
    space = spaces.Box(np.array([-1.0, -np.inf], np.float32), np.array([1.0, np.inf], np.float32))
    bins = ActionBins(ActionSpec(space), ActionConfig(), use_bins=True)
    with pytest.raises(ValueError, match="action dimension 1 has an infinite bound"):
        bins.encode(torch.zeros(3, 2))
    bins.fit(torch.as_tensor(np.random.default_rng(3).normal(size=(100, 2)).astype(np.float32)))
    assert bins.decode(bins.encode(torch.zeros(3, 2))).shape == (3, 2)


@pytest.mark.parametrize("bad, message", [({"num_bins": 1}, "num_bins"), ({"continuous": "tokens"}, "continuous"),
                                          ({"bin_edges": "kmeans"}, "bin_edges")])
def test_bad_configs_are_named(bad, message):
    with pytest.raises(ValueError, match=message):
        ActionConfig(**bad)


def test_auto_bins_for_likelihood_heads_only():
    box = spaces.Box(-1, 1, (2,), np.float32)
    obs = spaces.Box(-1, 1, (3,), np.float32)
    for method in ("independent", "autoregressive", "variational", "joint"):
        assert stochact.make_policy(method, obs, box, **SMALL).action_bins.active
    for method in ("deterministic", "gan"):
        assert not stochact.make_policy(method, obs, box, **SMALL).action_bins.active
    assert not stochact.make_policy("independent", obs, box, continuous="values", **SMALL).action_bins.active


def test_checkpoints_carry_the_bin_edges_and_decode_only_demonstrated_values(tmp_path):
    rng = np.random.default_rng(4)
    obs = rng.uniform(-1, 1, size=(400, 3)).astype(np.float32)
    actions = rng.choice(KEYS, size=(400, 2)).astype(np.float32)
    obs_space, act_space = spaces.Box(-1, 1, (3,), np.float32), spaces.Box(-1, 1, (2,), np.float32)
    policy = stochact.make_policy("autoregressive", obs_space, act_space, **SMALL)
    stochact.train(policy, stochact.Demonstrations(obs, actions), steps=20, batch_size=32, progress=False)
    policy.save(tmp_path / "p")
    loaded = stochact.load_policy(tmp_path / "p")
    torch.testing.assert_close(loaded.action_bins.edges, policy.action_bins.edges)
    sampled = loaded.sample(obs[:50], generator=torch.Generator().manual_seed(0))
    assert set(np.unique(sampled)) <= set(KEYS.tolist())


def test_the_head_layout_marks_which_categories_are_bins_of_continuous_values():
    mixed = spaces.Tuple((spaces.Discrete(3), spaces.Box(-1, 1, (2,), np.float32)))
    bins = ActionBins(ActionSpec(mixed), ActionConfig(bin_offsets=True), use_bins=True)
    head = bins.head_spec  # Discrete(3), then per Box value: its bin, its offset
    assert [(d.kind, d.binned) for d in head.dims] == [
        ("categorical", False), ("categorical", True), ("continuous", False), ("categorical", True), ("continuous", False)
    ]
    assert head.from_continuous and not ActionSpec(spaces.MultiDiscrete([3, 2])).from_continuous
    assert [d.binned for d in head.repeated(2).dims] == [False, True, False, True, False] * 2


def smooth_and_two_valued(n: int = 400, seed: int = 5) -> stochact.Demonstrations:
    """A proportional controller's smooth dimension beside a two-valued gripper, as Meta-World's experts act."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, size=(n, 3)).astype(np.float32)
    actions = np.stack([np.tanh(obs[:, 0] + 0.1 * rng.normal(size=n)), rng.choice([-1.0, 1.0], n)], 1)
    return stochact.Demonstrations(obs, actions.astype(np.float32))


@pytest.mark.parametrize("method", ["independent", "autoregressive"])
def test_auto_keeps_few_valued_dimensions_exact_and_gives_smooth_ones_as_values(method, tmp_path):
    data = smooth_and_two_valued()
    obs_space, act_space = spaces.Box(-1, 1, (3,), np.float32), spaces.Box(-1, 1, (2,), np.float32)
    policy = stochact.make_policy(method, obs_space, act_space, demonstrations=data, **SMALL)
    assert (policy.config.action.continuous, policy.config.action.binned_dims) == ("bins", (1,))
    assert [d.kind for d in policy.action_bins.head_spec.dims] == ["continuous", "categorical"]
    stochact.train(policy, data, steps=20, batch_size=32, progress=False)
    assert policy.action_bins.describe() == "0: values; 1: exact (2 values)"
    policy.save(tmp_path / "p")
    loaded = stochact.load_policy(tmp_path / "p")
    assert loaded.config.action.binned_dims == (1,)
    sampled = loaded.sample(data.observations[:200], generator=torch.Generator().manual_seed(0))
    assert set(np.unique(sampled[:, 1])) <= {-1.0, 1.0}  # the gripper only ever takes a demonstrated value
    assert len(np.unique(sampled[:, 0])) > 100  # the smooth dimension is not quantised


@pytest.mark.parametrize("method", ["independent", "autoregressive", "variational", "joint"])
def test_auto_on_few_valued_actions_is_todays_bins_to_the_bit(method):
    rng = np.random.default_rng(6)
    data = stochact.Demonstrations(rng.uniform(-1, 1, size=(300, 3)).astype(np.float32),
                                   rng.choice(KEYS, size=(300, 2)).astype(np.float32))
    obs_space, act_space = spaces.Box(-1, 1, (3,), np.float32), spaces.Box(-1, 1, (2,), np.float32)
    auto = stochact.make_policy(method, obs_space, act_space, seed=1, demonstrations=data, **SMALL)
    bins = stochact.make_policy(method, obs_space, act_space, seed=1, demonstrations=data, continuous="bins", **SMALL)
    assert auto.action_bins.binned == bins.action_bins.binned == [0, 1]
    for policy in (auto, bins):
        stochact.train(policy, data, steps=10, batch_size=32, seed=2, progress=False)
    for (name, a), b in zip(auto.state_dict().items(), bins.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)


def test_auto_bins_every_dimension_for_the_variational_and_joint_heads_and_where_a_bin_option_is_set():
    data = smooth_and_two_valued()
    obs_space, act_space = spaces.Box(-1, 1, (3,), np.float32), spaces.Box(-1, 1, (2,), np.float32)
    for method in ("variational", "joint"):
        policy = stochact.make_policy(method, obs_space, act_space, demonstrations=data, num_bins=8, **SMALL)
        assert policy.action_bins.binned == [0, 1] and policy.config.action.binned_dims is None, method
    for option in ({"bin_edges": "uniform"}, {"bin_offsets": True}, {"within_bin": "learned"}):
        policy = stochact.make_policy("autoregressive", obs_space, act_space, demonstrations=data, **option, **SMALL)
        assert policy.action_bins.binned == [0, 1], option
    smooth_only = stochact.Demonstrations(data.observations, data.actions[:, :1].copy())
    one = stochact.make_policy("autoregressive", obs_space, spaces.Box(-1, 1, (1,), np.float32),
                               demonstrations=smooth_only, **SMALL)
    assert one.config.action.continuous == "values" and not one.action_bins.active


@pytest.mark.parametrize("binned, message", [((1, 1), "distinct"), ((-1,), "distinct"), ((2,), "not continuous")])
def test_binned_dimensions_must_name_continuous_dimensions_once(binned, message):
    space = spaces.Tuple((spaces.Box(-1, 1, (2,), np.float32), spaces.Discrete(3)))
    with pytest.raises(ValueError, match=message):
        ActionBins(ActionSpec(space), ActionConfig(continuous="bins", binned_dims=binned), use_bins=True)

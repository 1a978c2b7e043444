"""The batch-1 sampling paths (one noise draw, incremental autoregressive steps) and `Policy.sample_many`.

The likelihood (`log_prob`, teacher forcing) defines each head's distribution; the samplers are checked against it.
The autoregressive sampler, which keeps views of its weights between calls, is checked bit for bit against a
reference that takes them afresh on every call.
"""

import itertools

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.model.heads.distributions import draw_noise, sample_with_noise

METHODS = stochact.methods()
VECTOR = spaces.Box(-1.0, 1.0, (3,), np.float32)
DICT = spaces.Dict({"image": spaces.Box(0, 255, (24, 24, 3), np.uint8), "ee_pos": spaces.Box(-1, 1, (3,), np.float32)})
DISCRETE = spaces.MultiDiscrete([3, 3, 3, 2])
CONTINUOUS = spaces.Box(0.0, 1.0, (2,), np.float32)
SMALL = {"hidden_sizes": (32, 32), "trunk_sizes": (32,), "feature_dim": 16, "cnn_channels": (8, 8), "image_features": 16}


def observations(space, n, seed=0):
    rng = np.random.default_rng(seed)
    if isinstance(space, spaces.Dict):
        return {k: _leaf(s, n, rng) for k, s in space.spaces.items()}
    return _leaf(space, n, rng)


def _leaf(space, n, rng):
    if space.dtype == np.uint8:
        return rng.integers(0, 256, size=(n, *space.shape), dtype=np.uint8)
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)


def first_row(obs):
    return {k: v[0] for k, v in obs.items()} if isinstance(obs, dict) else obs[0]


def repeat_row(obs, n):
    return {k: np.repeat(v[:1], n, axis=0) for k, v in obs.items()} if isinstance(obs, dict) else np.repeat(obs[:1], n, axis=0)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("observation_space", [VECTOR, DICT], ids=["vector", "dict"])
@pytest.mark.parametrize("action_space", [DISCRETE, CONTINUOUS], ids=["discrete", "continuous"])
def test_sample_many_shapes_and_seeding(method, observation_space, action_space):
    if method == "joint" and isinstance(action_space, spaces.Box):
        pytest.skip("joint needs categorical actions")
    policy = stochact.make_policy(method, observation_space, action_space, **SMALL)
    obs = observations(observation_space, 3)
    many = policy.sample_many(obs, 5, generator=torch.Generator().manual_seed(0))
    assert many.shape == (3, 5, *action_space.shape) and many.dtype == action_space.dtype
    assert all(action_space.contains(a) for a in many.reshape(-1, *action_space.shape))
    again = policy.sample_many(obs, 5, generator=torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(many, again)
    single = policy.sample_many(first_row(obs), 5, generator=torch.Generator().manual_seed(0))
    assert single.shape == (5, *action_space.shape)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("observation_space", [VECTOR, DICT], ids=["vector", "dict"])
def test_sample_many_equals_sample_on_copies_under_a_seed(method, observation_space):
    """Repeating the features is the same computation as encoding n copies, so one seed gives the same draws."""
    action_space = DISCRETE if method == "joint" else spaces.Tuple((spaces.Discrete(3), spaces.Box(-5, 5, (2,), np.float32)))
    policy = stochact.make_policy(method, observation_space, action_space, **SMALL)
    obs = observations(observation_space, 1)
    many = policy.sample_many(first_row(obs), 50, generator=torch.Generator().manual_seed(7))
    copies = policy.sample(repeat_row(obs, 50), generator=torch.Generator().manual_seed(7))
    np.testing.assert_allclose(np.asarray(many, np.float64), np.asarray(copies, np.float64), atol=1e-4)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("observation_space", [VECTOR, DICT], ids=["vector", "dict"])
def test_sample_takes_one_unbatched_observation_as_env_step_gives_it(method, observation_space):
    policy = stochact.make_policy(method, observation_space, DISCRETE, **SMALL)
    obs = observations(observation_space, 1)
    action = policy.sample(first_row(obs), generator=torch.Generator().manual_seed(3))
    batched = policy.sample(obs, generator=torch.Generator().manual_seed(3))
    assert action.shape == DISCRETE.shape and DISCRETE.contains(action)
    np.testing.assert_array_equal(action, batched[0])


def test_sample_many_rejects_a_non_positive_count():
    policy = stochact.make_policy("independent", VECTOR, DISCRETE, **SMALL)
    with pytest.raises(ValueError, match="positive"):
        policy.sample_many(np.zeros(3, np.float32), 0)


def _sharpen(policy, scale=4.0):
    """Scale every weight so the random-init distribution is far from uniform (a stronger test)."""
    with torch.no_grad():
        for parameter in policy.head.parameters():
            parameter.mul_(scale)


@pytest.mark.parametrize(
    "method, order", [("autoregressive", None), ("autoregressive", (2, 0, 1)), ("independent", None)]
)
def test_categorical_sample_frequencies_match_the_likelihood(method, order):
    space = spaces.MultiDiscrete([3, 2, 2])
    extra = {"order": order} if order is not None else {}
    policy = stochact.make_policy(method, VECTOR, space, **SMALL, **extra)
    _sharpen(policy)
    obs = np.full(3, 0.3, np.float32)
    n = 40_000
    draws = policy.sample_many(obs, n, generator=torch.Generator().manual_seed(0))  # (n, 3)
    every = np.array(list(itertools.product(range(3), range(2), range(2))))
    p = np.exp(policy.log_prob(np.repeat(obs[None], len(every), axis=0), every))
    assert p.max() > 0.2, "sharpening should make the distribution far from uniform"
    freq = np.array([np.all(draws == a, axis=1).mean() for a in every])
    np.testing.assert_array_less(np.abs(freq - p), 4.5 * np.sqrt(p * (1 - p) / n) + 1e-3)


@pytest.mark.parametrize("method", ["autoregressive", "independent"])
def test_continuous_sample_mass_matches_the_likelihood(method):
    """Mixture dimensions: bin the samples and compare with exp(log_prob) integrated over the same bins."""
    space = spaces.Box(-100.0, 100.0, (2,), np.float32)  # wide, so the env-layout clip never bites
    policy = stochact.make_policy(method, VECTOR, space, continuous="values", **SMALL)
    _sharpen(policy, 2.0)
    if method == "autoregressive":  # couple dimension 1 strongly to dimension 0, so dropping the coupling shows
        with torch.no_grad():
            policy.head.first_weight[policy.head.feature_dim :] *= 5.0
    obs = np.full(3, -0.2, np.float32)
    n = 40_000
    draws = policy.sample_many(obs, n, generator=torch.Generator().manual_seed(1))  # (n, 2)
    centre = np.median(draws, axis=0)
    edges = [np.concatenate([[-np.inf], c + np.array([-1.0, 0.0, 1.0]), [np.inf]]) for c in centre]
    # Density on a fine grid (the action statistics are the identity: make_policy fits no normalisation).
    lo, hi = draws.min(axis=0) - 3, draws.max(axis=0) + 3
    axes = [np.linspace(lo[i], hi[i], 401) for i in range(2)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2).astype(np.float32)
    density = np.exp(policy.log_prob(np.repeat(obs[None], len(grid), axis=0), grid)).reshape(401, 401)
    cell = (axes[0][1] - axes[0][0]) * (axes[1][1] - axes[1][0])
    assert density.sum() * cell == pytest.approx(1.0, abs=0.02)
    index = [np.digitize(axes[i], edges[i]) - 1 for i in range(2)]
    expected = np.array([[density[np.ix_(index[0] == a, index[1] == b)].sum() * cell for b in range(4)] for a in range(4)])
    bins = [np.digitize(draws[:, i], edges[i]) - 1 for i in range(2)]
    freq = np.array([[np.mean((bins[0] == a) & (bins[1] == b)) for b in range(4)] for a in range(4)])
    np.testing.assert_array_less(np.abs(freq - expected), 4.5 * np.sqrt(expected * (1 - expected) / n) + 0.01)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("method", ["independent", "autoregressive"])
def test_a_cpu_generator_seeds_a_cuda_policy(method):
    policy = stochact.make_policy(method, VECTOR, spaces.Tuple((spaces.Discrete(3), CONTINUOUS)), **SMALL).to("cuda")
    obs = observations(VECTOR, 4)
    first = policy.sample_many(obs, 8, generator=torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(first, policy.sample_many(obs, 8, generator=torch.Generator().manual_seed(0)))


def reference_autoregressive_sample(head, features, generator):
    """`AutoregressiveHead.sample` with every weight view taken afresh from the parameters on each call, op for op
    the same arithmetic: the views the head keeps between calls must give the same bits."""
    batch, num_dims, cfg = len(features), len(head.dims), head.config
    gumbels, normals = draw_noise(head.dims, cfg.num_components, batch, generator, features.device)
    normals = iter(n.mul_(0.0) if cfg.low_noise else n for n in normals)
    first = head.first_weight
    pre = torch.addmm(head.first_bias, features, first[: head.feature_dim])
    blocks = pre.view(batch, num_dims, head.hidden).unbind(1)
    values = []
    for k, dim in enumerate(head.dims):
        h = blocks[k].relu()
        for i in range(len(head.weights)):
            h = torch.addmm(head.biases[i][k], h, head.weights[i][k])
            if i < len(head.weights) - 1:
                h = h.relu_()
        h = h[:, : head.sizes[k]]
        value = sample_with_noise(dim, h, gumbels[k], None if dim.kind == "categorical" else next(normals), cfg)
        values.append(value)
        if k < num_dims - 1:
            if dim.kind == "categorical":
                pre.add_(first.index_select(0, value + head.offsets[k]))
            else:
                pre.addmm_(value.unsqueeze(1), first[head.offsets[k] : head.offsets[k] + 1])
    out = torch.stack(values, dim=1).float()
    return out if head.inverse_order is None else out.index_select(1, head.inverse_order)


AUTOREGRESSIVE_SPECS = {
    "categorical": (DISCRETE, {}),
    "continuous-binned": (spaces.Box(-1.0, 1.0, (3,), np.float32), {"continuous": "bins"}),
    "continuous-values": (spaces.Box(-1.0, 1.0, (3,), np.float32), {"continuous": "values"}),
    "continuous-values-low-noise": (spaces.Box(-1.0, 1.0, (2,), np.float32), {"continuous": "values", "low_noise": True}),
    "mixed": (spaces.Tuple((spaces.Discrete(3), spaces.Box(-5, 5, (2,), np.float32))), {"continuous": "values"}),
    "mixed-reordered-top-p": (
        spaces.Tuple((spaces.Discrete(3), spaces.Box(-5, 5, (2,), np.float32))),
        {"continuous": "values", "order": (2, 0, 1), "top_p": 0.9},
    ),
    "one-hidden-layer": (DISCRETE, {"hidden_sizes": (32,)}),
}


def _autoregressive_head(name):
    action_space, options = AUTOREGRESSIVE_SPECS[name]
    policy = stochact.make_policy("autoregressive", VECTOR, action_space, **{**SMALL, **options})
    _sharpen(policy, 3.0)
    with torch.no_grad():  # strong coupling between dimensions, so a dropped or misplaced update changes samples
        policy.head.first_weight[policy.head.feature_dim :] *= 5.0
    return policy.head


def _features(head, batch, seed):
    return torch.randn(batch, head.feature_dim, generator=torch.Generator().manual_seed(1000 + seed))


@pytest.mark.parametrize("name", list(AUTOREGRESSIVE_SPECS))
@pytest.mark.parametrize("batch", [1, 64])
def test_autoregressive_sample_is_bit_identical_to_the_reference(name, batch):
    head = _autoregressive_head(name)
    for seed in range(4):
        features = _features(head, batch, seed)
        with torch.inference_mode():
            fast = head.sample(features, torch.Generator().manual_seed(seed))
            reference = reference_autoregressive_sample(head, features, torch.Generator().manual_seed(seed))
        assert fast.shape == (batch, len(head.dims))
        assert torch.equal(fast, reference), f"seed {seed}: {fast[:2]} vs {reference[:2]}"
    if batch == 64:
        assert len(torch.unique(fast, dim=0)) > 1, "the draws should vary across the batch"


def test_autoregressive_sampling_follows_weight_updates_in_place_and_replaced():
    """The kept weight views see an optimiser step and `load_state_dict` (in place), and are made again when the
    parameters get new storage (`load_state_dict(assign=True)`, a dtype change)."""
    head = _autoregressive_head("mixed")
    features = _features(head, 8, 0)

    def check():
        with torch.no_grad():
            fast = head.sample(features, torch.Generator().manual_seed(5))
            reference = reference_autoregressive_sample(head, features, torch.Generator().manual_seed(5))
        assert torch.equal(fast, reference)
        return fast

    before = check()
    optimiser = torch.optim.SGD(head.parameters(), lr=0.5)
    loss = -head.log_prob(features, before).mean()
    loss.backward()
    optimiser.step()
    after_step = check()
    assert not torch.equal(after_step, before), "the step should change some draw"

    other = _autoregressive_head("mixed")
    with torch.no_grad():
        for parameter in other.parameters():
            parameter.add_(0.3)
    head.load_state_dict(other.state_dict())
    loaded = check()
    head.load_state_dict(_autoregressive_head("mixed").state_dict(), assign=True)
    assert torch.equal(check(), before)
    assert not torch.equal(loaded, before)

    head.double()
    features = features.double()
    check()

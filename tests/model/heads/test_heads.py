"""One suite over every registered method: build, train a little, sample, save, load."""

import json

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.data.synthetic import obstacle

METHODS = stochact.methods()
VECTOR = spaces.Box(-1.0, 1.0, (3,), np.float32)
DICT = spaces.Dict({"image": spaces.Box(0, 255, (24, 24, 3), np.uint8), "ee_pos": spaces.Box(-1, 1, (3,), np.float32)})
DISCRETE = spaces.MultiDiscrete([3, 3, 3, 2])
CONTINUOUS = spaces.Box(0.0, 1.0, (2,), np.float32)
SMALL = {"hidden_sizes": (32,), "trunk_sizes": (32,), "feature_dim": 16, "cnn_channels": (8, 8), "image_features": 16}


def random_batch(space, n, rng):
    if isinstance(space, spaces.Dict):
        return {k: random_batch(s, n, rng) for k, s in space.spaces.items()}
    if space.dtype == np.uint8:
        return rng.integers(0, 256, size=(n, *space.shape), dtype=np.uint8)
    if isinstance(space, spaces.MultiDiscrete):
        return rng.integers(0, space.nvec, size=(n, len(space.nvec)))
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("observation_space", [VECTOR, DICT], ids=["vector", "dict"])
@pytest.mark.parametrize("action_space", [DISCRETE, CONTINUOUS], ids=["discrete", "continuous"])
def test_train_sample_save_load(method, observation_space, action_space, tmp_path):
    rng = np.random.default_rng(0)
    demos = stochact.Demonstrations(random_batch(observation_space, 64, rng), random_batch(action_space, 64, rng))
    policy = stochact.make_policy(method, observation_space, action_space, **SMALL)
    history = stochact.train(policy, demos, steps=5, batch_size=16, seed=0, progress=False, log_every=2, log_path=tmp_path / "log.jsonl")
    assert np.isfinite(history[-1]["loss"])
    assert (tmp_path / "log.jsonl").read_text().count("\n") == len(history)

    obs = random_batch(observation_space, 7, rng)
    actions = policy.sample(obs, generator=torch.Generator().manual_seed(1))
    assert actions.shape == (7, *action_space.shape) and actions.dtype == action_space.dtype
    assert all(action_space.contains(a) for a in actions)

    policy.save(tmp_path / "policy")
    loaded = stochact.load_policy(tmp_path / "policy")
    assert not loaded.training
    again = loaded.sample(obs, generator=torch.Generator().manual_seed(1))
    np.testing.assert_array_equal(actions, again)


@pytest.mark.parametrize("method", METHODS)
def test_training_is_deterministic_on_cpu(method):
    problem = obstacle(num_samples=256)
    results = []
    for _ in range(2):
        policy = stochact.make_policy(method, problem.observation_space, problem.action_space, **SMALL)
        stochact.train(policy, problem.demonstrations, steps=10, batch_size=32, seed=3, progress=False)
        results.append(policy.sample(problem.probes, generator=torch.Generator().manual_seed(0)))
    np.testing.assert_array_equal(*results)


@pytest.mark.parametrize("method", ["independent", "autoregressive", "joint", "deterministic", "variational"])
def test_log_prob_is_a_normalised_likelihood_over_the_joint_space(method):
    """Summing p(a|o) over every joint action gives 1 (the variational ELBO gives at most 1)."""
    space = spaces.MultiDiscrete([3, 2, 2])
    policy = stochact.make_policy(method, VECTOR, space, **SMALL)
    obs = np.zeros((12, 3), np.float32)
    every = np.array([[a, b, c] for a in range(3) for b in range(2) for c in range(2)])
    total = np.exp(policy.log_prob(obs, every)).sum()
    if method == "variational":
        assert total <= 1.0 + 1e-4
    else:
        assert total == pytest.approx(1.0, abs=1e-4)


def test_gan_methods_have_no_likelihood():
    policy = stochact.make_policy("gan", VECTOR, DISCRETE, **SMALL)
    with pytest.raises(NotImplementedError, match="log-likelihood"):
        policy.log_prob(np.zeros((1, 3), np.float32), np.zeros((1, 4), np.int64))


def test_autoregressive_order_is_configurable_and_validated():
    policy = stochact.make_policy("autoregressive", VECTOR, DISCRETE, order=(3, 2, 1, 0), **SMALL)
    assert policy.head.order == (3, 2, 1, 0)
    with pytest.raises(ValueError, match="permutation"):
        stochact.make_policy("autoregressive", VECTOR, DISCRETE, order=(0, 0, 1, 2))


def test_joint_head_refuses_what_it_cannot_model():
    with pytest.raises(ValueError, match="all-categorical"):
        stochact.make_policy("joint", VECTOR, CONTINUOUS, continuous="values")
    with pytest.raises(ValueError, match="at most 4096"):  # four dimensions of 32 bins
        stochact.make_policy("joint", VECTOR, spaces.Box(-1, 1, (4,), np.float32))
    with pytest.raises(ValueError, match="at most 4096"):
        stochact.make_policy("joint", VECTOR, spaces.MultiDiscrete([10] * 4))


def test_variational_anneals_its_exact_objective_into_the_negative_log_likelihood():
    policy = stochact.make_policy("variational", VECTOR, DISCRETE, annealing=0.5, annealing_start=0.2, **SMALL)
    rng = np.random.default_rng(0)
    features = policy.encoder(policy.observation_tensors(random_batch(VECTOR, 32, rng)))
    actions = torch.as_tensor(random_batch(DISCRETE, 32, rng))
    nll = -policy.head.log_prob(features, actions).mean()
    for progress, tempered in [(0.0, True), (0.25, True), (0.5, False), (0.9, False)]:
        loss, metrics = policy.head.loss(features, actions, progress)
        objective = loss - metrics["posterior_fit"]
        assert metrics["nll"] == pytest.approx(nll.item(), rel=1e-5)
        # Tempering with t < 1 only lowers -(1/t) log sum exp(t x) below the NLL (a power mean of the likelihoods).
        assert (objective.item() < nll.item() - 1e-3) if tempered else objective.item() == pytest.approx(nll.item(), rel=1e-5)
    for bad, message in [({"annealing": 1.5}, "annealing must be"), ({"annealing_start": 0.0}, "annealing_start must")]:
        with pytest.raises(ValueError, match=message):
            stochact.make_policy("variational", VECTOR, DISCRETE, **bad)


def test_variational_decoder_is_autoregressive_for_continuous_actions_and_still_a_normalised_likelihood():
    from stochact.model.heads.autoregressive import AutoregressiveHead
    from stochact.model.heads.distributions import Factorized

    decoder = lambda space, **kw: type(stochact.make_policy("variational", VECTOR, space, **kw, **SMALL).head.decoder)
    assert decoder(DISCRETE) is Factorized  # the paper's decoder for categorical actions
    assert decoder(CONTINUOUS) is AutoregressiveHead  # binned
    assert decoder(CONTINUOUS, continuous="values") is AutoregressiveHead
    assert decoder(CONTINUOUS, decoder="factorized") is Factorized
    assert decoder(DISCRETE, decoder="autoregressive") is AutoregressiveHead
    with pytest.raises(ValueError, match="decoder must be"):
        decoder(DISCRETE, decoder="made")
    latent = lambda **kw: stochact.make_policy("variational", VECTOR, CONTINUOUS, **kw, **SMALL).head.latent
    assert (latent(), latent(bin_offsets=True), latent(continuous="values")) == ("categorical", "categorical", "gaussian")
    space = spaces.MultiDiscrete([3, 2, 2])
    policy = stochact.make_policy("variational", VECTOR, space, decoder="autoregressive", **SMALL)
    every = np.array([[a, b, c] for a in range(3) for b in range(2) for c in range(2)])
    assert np.exp(policy.log_prob(np.zeros((12, 3), np.float32), every)).sum() == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("keyboard", [True, False], ids=["keyboard_values", "smooth_values"])
def test_variational_decoder_for_binned_actions_is_settled_by_the_demonstrations(keyboard, tmp_path):
    from stochact.model.heads.autoregressive import AutoregressiveHead
    from stochact.model.heads.distributions import Factorized

    rng = np.random.default_rng(0)
    observations = random_batch(VECTOR, 200, rng)
    actions = rng.choice([0.0, 0.3, 1.0], size=(200, 2)) if keyboard else rng.uniform(0.0, 1.0, size=(200, 2))
    data = stochact.Demonstrations(observations, actions.astype(np.float32))
    assert type(stochact.make_policy("variational", VECTOR, CONTINUOUS, **SMALL).head.decoder) is AutoregressiveHead
    policy = stochact.make_policy("variational", VECTOR, CONTINUOUS, demonstrations=data, **SMALL)
    expected = Factorized if keyboard else AutoregressiveHead
    assert type(policy.head.decoder) is expected  # settled before the build, not at the first fit
    settled = policy.config
    assert settled.head.decoder == ("factorized" if keyboard else "autoregressive")
    stochact.train(policy, data, steps=3, batch_size=16, seed=0, progress=False)
    assert policy.config == settled and type(policy.head.decoder) is expected
    saved = policy.save(tmp_path / "policy")
    assert json.loads((saved / "policy.json").read_text())["policy"]["head"]["decoder"] == policy.config.head.decoder
    probe = observations[:5]
    for loaded in (stochact.load_policy(saved),):
        assert type(loaded.head.decoder) is expected
        assert np.allclose(loaded.log_prob(probe, actions[:5].astype(np.float32)), policy.log_prob(probe, actions[:5].astype(np.float32)), atol=1e-5)
    if keyboard:
        assert set(np.unique(loaded.sample(random_batch(VECTOR, 64, rng)))) <= {0.0, np.float32(0.3), 1.0}


def test_unknown_method_and_option_are_named():
    with pytest.raises(ValueError, match="unknown method 'pixelcnn'.*autoregressive"):
        stochact.make_policy("pixelcnn", VECTOR, DISCRETE)
    with pytest.raises(ValueError, match="unknown option.*'hiden_sizes'"):
        stochact.make_policy("independent", VECTOR, DISCRETE, hiden_sizes=(3,))
    with pytest.raises(ValueError, match="num_components"):
        stochact.make_policy("independent", VECTOR, CONTINUOUS, num_components=0)


def test_random_shift_augmentation_changes_training_batches_only():
    policy = stochact.make_policy("independent", DICT, DISCRETE, random_shift=2, **SMALL)
    obs = policy.observation_tensors(random_batch(DICT, 4, np.random.default_rng(0)))
    torch.manual_seed(0)
    plain = policy.encoder(obs)
    assert torch.equal(plain, policy.encoder(obs))
    assert not torch.equal(plain, policy.encoder(obs, augment=True))

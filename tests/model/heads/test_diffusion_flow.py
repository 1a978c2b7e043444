"""The iterative generative heads: their shared machinery, and fidelity on random ground-truth joints.

The fidelity bounds sit above figures measured with these budgets (benchmarks/bench_random_joints_generative.py
prints them for more problems), with a margin for platform differences.
"""

import functools

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.data.random_joints import random_categorical_joint, random_continuous_joint
from stochact.model.heads.diffusion import DiffusionConfig, cosine_alphas_cumprod
from stochact.model.heads.flow import FlowConfig

METHODS = ["diffusion", "flow"]
VECTOR = spaces.Box(-1.0, 1.0, (3,), np.float32)
MIXED = spaces.Tuple((spaces.Discrete(3), spaces.Box(-1.0, 1.0, (2,), np.float32), spaces.Discrete(2)))
SMALL = {"hidden_sizes": (32, 32), "trunk_sizes": (32,), "feature_dim": 16}
STEPS = 2000


@functools.cache
def trained(method: str, problem_name: str):
    problem = {"continuous": lambda: random_continuous_joint(1), "categorical": lambda: random_categorical_joint(0)}[problem_name]()
    policy = stochact.make_policy(method, problem.observation_space, problem.action_space)
    stochact.train(policy, problem.demonstrations, steps=STEPS, seed=0, progress=False)
    return problem, policy


@pytest.mark.slow  # 2000 steps of the full-size heads
@pytest.mark.parametrize("method", METHODS)
def test_continuous_joint_is_reproduced_near_the_sampling_floor(method):
    problem, policy = trained(method, "continuous")
    result = problem.measure(policy)
    print(method, result)
    # Measured at 2000 steps: energy distance 0.0033 (diffusion, 20 sampling steps), 0.0055 (flow, 10), a second draw
    # of the truth 0.002; off-support 0.9% and 2.0% (diffusion with 10 steps: 2.5%; with one noise draw per action
    # 4.1%, flow 5.6%).
    assert result["energy_distance"] <= 0.02
    assert result["off_support"] <= 0.045


@pytest.mark.slow  # 2000 steps of the full-size heads
@pytest.mark.parametrize("method", METHODS)
def test_categorical_joint_keeps_the_support(method):
    problem, policy = trained(method, "categorical")
    result = problem.measure(policy)
    print(method, result)
    # Measured: off-support 0.4% (diffusion), 0.07% (flow), worst probe 1%; TV 0.06 and 0.045 (500 draws per probe
    # over up to 4 modes leave about 0.03).
    assert result["off_support_max"] <= 0.03
    assert result["tv"] <= 0.1


@pytest.mark.parametrize("method", METHODS)
def test_sampling_is_seeded_by_the_generator_alone(method):
    policy = stochact.make_policy(method, VECTOR, MIXED, **SMALL)
    obs = np.zeros((6, 3), np.float32)
    torch.manual_seed(0)
    global_state = torch.get_rng_state()
    first = policy.sample(obs, generator=torch.Generator().manual_seed(3))
    assert torch.equal(torch.get_rng_state(), global_state)
    np.testing.assert_array_equal(first, policy.sample(obs, generator=torch.Generator().manual_seed(3)))
    assert not np.array_equal(first, policy.sample(obs, generator=torch.Generator().manual_seed(4)))


@pytest.mark.parametrize("method", METHODS)
def test_the_fast_sampling_path_is_the_denoiser(method):
    """Sampling splits the first layer into a per-call, per-time and per-step share; it must add up to `forward`."""
    head = stochact.make_policy(method, VECTOR, MIXED, **SMALL).head
    features, x = torch.randn(5, 16), torch.randn(5, head.width)
    predict = head.denoiser.conditioned(features, head.sampling_times)
    for i, t in enumerate(head.sampling_times):
        torch.testing.assert_close(predict(i, x), head.denoiser(features, x, t.expand(5)))


def test_categorical_dimensions_are_diffused_as_signed_one_hots():
    head = stochact.make_policy("flow", VECTOR, MIXED, **SMALL).head
    actions = torch.tensor([[2.0, 0.3, -0.5, 1.0], [0.0, -1.2, 0.7, 0.0]])
    encoded = head.encode(actions)
    torch.testing.assert_close(encoded[0], torch.tensor([-1.0, -1.0, 1.0, 0.3, -0.5, -1.0, 1.0]))
    torch.testing.assert_close(head.decode(encoded), actions)
    torch.testing.assert_close(head.decode(encoded + 0.4 * torch.randn_like(encoded).clamp(-1, 1))[:, [0, 3]], actions[:, [0, 3]])


def test_diffusion_schedule_and_trailing_ddim_levels():
    alphas = cosine_alphas_cumprod(100)
    assert alphas[0] > 0.999 and alphas[-1] < 1e-3 and bool((alphas[1:] < alphas[:-1]).all())
    head = stochact.make_policy("diffusion", VECTOR, MIXED, sampling_steps=10, **SMALL).head
    assert head.sampling_levels().tolist() == [99, 89, 79, 69, 59, 49, 39, 29, 19, 9]


def test_stochastic_ddim_draws_fresh_noise_from_the_generator_only():
    deterministic, stochastic = (stochact.make_policy("diffusion", VECTOR, MIXED, eta=eta, seed=0, **SMALL) for eta in (0.0, 1.0))
    obs = np.zeros((64, 3), np.float32)
    draws = [p.sample(obs, generator=torch.Generator().manual_seed(5)) for p in (deterministic, stochastic, stochastic)]
    np.testing.assert_array_equal(draws[1], draws[2])
    assert not np.array_equal(draws[0][:, 1:3], draws[1][:, 1:3]), "eta = 1 adds noise on the way"


def test_diffusion_clips_to_the_demonstrated_range():
    policy = stochact.make_policy("diffusion", VECTOR, spaces.Box(-10.0, 10.0, (2,), np.float32), **SMALL)
    rng = np.random.default_rng(0)
    demos = stochact.Demonstrations(rng.uniform(-1, 1, (200, 3)).astype(np.float32), rng.uniform(2, 3, (200, 2)).astype(np.float32))
    stochact.train(policy, demos, steps=1, progress=False)
    samples = policy.sample(rng.uniform(-1, 1, (100, 3)).astype(np.float32), generator=torch.Generator().manual_seed(0))
    assert (samples.min(0) >= demos.actions.min(0) - 1e-4).all() and (samples.max(0) <= demos.actions.max(0) + 1e-4).all()


@pytest.mark.parametrize("method", METHODS)
def test_no_tractable_likelihood(method):
    policy = stochact.make_policy(method, VECTOR, MIXED, **SMALL)
    with pytest.raises(NotImplementedError, match="log-likelihood"):
        policy.log_prob(np.zeros((1, 3), np.float32), np.zeros((1, 4), np.float32))


@pytest.mark.parametrize(
    "config, options, message",
    [
        (FlowConfig, {"sampling_steps": 0}, "sampling_steps"),
        (FlowConfig, {"time_embedding_size": 7}, "time_embedding_size"),
        (FlowConfig, {"low_noise_emphasis": 0.5}, "low_noise_emphasis"),
        (FlowConfig, {"lr_scale": 0.0}, "lr_scale"),
        (DiffusionConfig, {"sampling_steps": 50, "train_timesteps": 20}, "train_timesteps"),
        (DiffusionConfig, {"eta": 1.5}, "eta must be in"),
        (FlowConfig, {"solver": "rk4"}, "solver must be"),
        (FlowConfig, {"solver": "midpoint", "sampling_steps": 5}, "must be even"),
    ],
)
def test_configs_reject_bad_values(config, options, message):
    with pytest.raises(ValueError, match=message):
        config(**options)


@pytest.mark.parametrize("method", METHODS)
def test_each_action_is_noised_several_times_per_step(method):
    head = stochact.make_policy(method, VECTOR, MIXED, noise_draws=3, **SMALL).head
    seen = []
    head.denoiser.register_forward_hook(lambda module, inputs, output: seen.append((inputs[0], inputs[1])))
    features, actions = torch.randn(5, 16), torch.tensor([[2.0, 0.3, -0.5, 1.0]] * 5)
    torch.manual_seed(0)
    head.loss(features, actions, 0.5)
    (rows, noisy), = seen
    assert rows.shape == (15, 16) and torch.equal(rows[:5], rows[10:]), "one encoding, three noisings"
    assert not torch.allclose(noisy[:5], noisy[5:10]), "each copy gets its own noise"
    with pytest.raises(ValueError, match="noise_draws must be >= 1"):
        stochact.make_policy(method, VECTOR, MIXED, noise_draws=0)


@pytest.mark.slow  # the trained heads of the two tests above
@pytest.mark.parametrize("method", METHODS)
def test_fewer_sampling_steps_leave_more_samples_off_a_thin_support(method):
    # The same weights: the number of steps only changes how closely sampling follows the learned dynamics.
    # Measured: 3 steps leave 14% (diffusion) and 15% (flow) off the support, the defaults 0.9% and 2.0%.
    problem, policy = trained(method, "continuous")
    coarse = stochact.make_policy(method, problem.observation_space, problem.action_space, sampling_steps=3)
    coarse.load_state_dict(policy.state_dict())
    coarse_result, result = problem.measure(coarse), problem.measure(policy)
    print(method, coarse_result, result)
    assert coarse_result["off_support"] > result["off_support"] + 0.02


def test_the_midpoint_solver_is_second_order():
    # dx/dt = -x from x = 1 ends at exp(-1); with 10 velocity evaluations Euler is off by 0.019 and the midpoint
    # rule (5 steps) by 0.003.
    errors = {}
    for solver in ("euler", "midpoint"):
        head = stochact.make_policy("flow", VECTOR, spaces.Box(-1.0, 1.0, (1,), np.float32), solver=solver).head
        assert len(head.sampling_times) == 10 and torch.all(torch.diff(head.sampling_times) > 0)
        end = head.integrate(lambda i, x: -x, torch.ones(1, 1), generator=None)
        errors[solver] = abs(end.item() - np.exp(-1))
    assert errors["midpoint"] < errors["euler"] / 5

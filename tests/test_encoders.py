"""The observation encoder's inputs: what it feeds the trunk for goal-conditioned observations."""

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact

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

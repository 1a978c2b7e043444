"""The weight average that `train(ema_decay=...)` hands back is the moving average of the weights it trained."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact

DECAY, STEPS = 0.9, 40
OBSERVATION = spaces.Dict({"x": spaces.Box(-1.0, 1.0, (3,), np.float32)})
ACTION = spaces.MultiDiscrete([3, 3])


def _demos() -> stochact.Demonstrations:
    rng = np.random.default_rng(0)
    return stochact.Demonstrations({"x": rng.normal(size=(128, 3)).astype(np.float32)}, rng.integers(0, 3, size=(128, 2)))


@pytest.mark.parametrize("method", ["independent", "gan"])
def test_train_hands_back_the_moving_average_of_its_weights(method):
    """The average does not change the training run itself, so it can be recomputed from an unaveraged run's steps,
    with the documented warm-up: decay min(DECAY, (1 + n) / (10 + n)) after n updates."""
    averaged = stochact.make_policy(method, OBSERVATION, ACTION, seed=0)
    stochact.train(averaged, _demos(), steps=STEPS, progress=False, ema_decay=DECAY)

    plain = stochact.make_policy(method, OBSERVATION, ACTION, seed=0)
    step, expected, steps_done = plain.head.training_step, [], []

    def training_step(*args, **kwargs):
        metrics = step(*args, **kwargs)
        weights = [p.detach().clone() for p in plain.parameters()]
        if not expected:
            expected.extend(weights)
        else:
            decay = min(DECAY, (1 + len(steps_done)) / (10 + len(steps_done)))
            for average, weight in zip(expected, weights):
                average.mul_(decay).add_(weight, alpha=1 - decay)
        steps_done.append(1)
        return metrics

    plain.head.training_step = training_step
    stochact.train(plain, _demos(), steps=STEPS, progress=False)

    last = [p.detach() for p in plain.parameters()]
    for got, want, final in zip(averaged.parameters(), expected, last):
        torch.testing.assert_close(got.detach(), want)
    assert any(not torch.equal(want, final) for want, final in zip(expected, last))  # the average is not the last step


def test_a_decay_outside_0_1_is_refused_before_training():
    policy = stochact.make_policy("independent", OBSERVATION, ACTION, seed=0)
    before = [p.detach().clone() for p in policy.parameters()]
    with pytest.raises(ValueError, match=r"ema_decay must be in \(0, 1\), got 1.0"):
        stochact.train(policy, _demos(), steps=5, progress=False, ema_decay=1.0)
    assert all(torch.equal(a, b.detach()) for a, b in zip(before, policy.parameters()))

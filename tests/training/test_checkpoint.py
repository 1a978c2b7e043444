"""Checkpoint folders are swapped in whole: a failure at any point leaves a complete one to resume from."""

import os

import pytest
import torch
from gymnasium import spaces

import stochact
from stochact.training import checkpoint
from stochact.training.loop import make_optimizers

SMALL = {"hidden_sizes": (8,), "trunk_sizes": (8,), "feature_dim": 4}


@pytest.fixture
def parts():
    policy = stochact.make_policy("gan", spaces.Box(-1, 1, (3,)), spaces.MultiDiscrete([3, 2]), **SMALL)
    return policy, make_optimizers(policy, 1e-3), torch.Generator().manual_seed(0)


def _save(run_dir, parts, step):
    checkpoint.save(run_dir, *parts, checkpoint.Progress(step), {"run": 1})


@pytest.mark.parametrize("failing_replace", [1, 2], ids=["old-moved-aside", "new-moved-in"])
def test_a_swap_cut_short_keeps_a_complete_checkpoint(parts, tmp_path, monkeypatch, failing_replace):
    _save(tmp_path, parts, 10)
    calls = []
    real_replace = os.replace

    def replace(src, dst):
        calls.append(src)
        if len(calls) == failing_replace:
            raise OSError("killed")
        real_replace(src, dst)

    monkeypatch.setattr(checkpoint.os, "replace", replace)
    with pytest.raises(OSError, match="killed"):
        _save(tmp_path, parts, 20)
    monkeypatch.setattr(checkpoint.os, "replace", real_replace)
    assert checkpoint.saved_step(tmp_path) == 10
    assert checkpoint.restore(tmp_path, *parts, {"run": 1}, steps=30).step == 10
    _save(tmp_path, parts, 20)
    assert checkpoint.saved_step(tmp_path) == 20
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last"]


def test_a_write_cut_short_leaves_the_previous_checkpoint(parts, tmp_path, monkeypatch):
    _save(tmp_path, parts, 10)
    monkeypatch.setattr(checkpoint.torch, "save", lambda *args: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError, match="disk full"):
        _save(tmp_path, parts, 20)
    assert checkpoint.saved_step(tmp_path) == 10


def test_optimiser_and_rng_state_survive_the_round_trip(parts, tmp_path):
    policy, optimizers, batches = parts
    for optimizer in optimizers.values():  # one step each, so both Adams have moments to restore
        for p in (p for group in optimizer.param_groups for p in group["params"]):
            p.grad = torch.ones_like(p)
        optimizer.step()
    torch.manual_seed(5)
    batches.manual_seed(7)
    _save(tmp_path, parts, 3)
    expected = torch.rand(3), torch.rand(3, generator=batches)

    fresh = stochact.make_policy("gan", policy.observation_space, policy.action_space, seed=1, **SMALL)
    fresh_parts = fresh, make_optimizers(fresh, 1e-3), torch.Generator()
    checkpoint.restore(tmp_path, *fresh_parts, {"run": 1}, steps=10)
    assert torch.equal(torch.rand(3), expected[0]) and torch.equal(torch.rand(3, generator=fresh_parts[2]), expected[1])
    for name, tensor in policy.state_dict().items():
        assert torch.equal(fresh.state_dict()[name], tensor), name
    for name in ("generator", "discriminator"):
        saved, loaded = optimizers[name].state_dict()["state"], fresh_parts[1][name].state_dict()["state"]
        assert saved.keys() == loaded.keys() and saved
        for index in saved:
            assert all(torch.equal(saved[index][k], loaded[index][k]) for k in saved[index]), (name, index)

"""Checkpoints and bad input: every failure is a clear error, never a silent wrong answer."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from gymnasium import spaces

import stochact

OBS = spaces.Box(-1.0, 1.0, (3,), np.float32)
ACT = spaces.MultiDiscrete([3, 3])


@pytest.fixture
def saved(tmp_path):
    policy = stochact.make_policy("autoregressive", OBS, ACT, hidden_sizes=(16,))
    return policy, policy.save(tmp_path / "ckpt")


def test_checkpoint_is_safetensors_plus_json(saved):
    _, path = saved
    config = json.loads((path / "policy.json").read_text())
    assert config["policy"]["method"] == "autoregressive" and config["stochact_version"] == stochact.__version__
    assert config["policy"]["head"]["hidden_sizes"] == [16]
    assert (path / "model.safetensors").read_bytes()[8:9] == b"{"  # safetensors header, not a pickle
    assert sorted(p.name for p in path.iterdir()) == ["model.safetensors", "policy.json"]


def test_truncated_weights_are_reported(saved):
    _, path = saved
    weights = path / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(ValueError, match="damaged or truncated"):
        stochact.load_policy(path)


def test_unknown_method_is_reported(saved):
    _, path = saved
    config = json.loads((path / "policy.json").read_text())
    config["policy"]["method"] = "pixelcnn"
    (path / "policy.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="unknown method 'pixelcnn'"):
        stochact.load_policy(path)


def test_weights_of_another_architecture_are_reported(saved, tmp_path):
    _, path = saved
    other = stochact.make_policy("autoregressive", OBS, ACT, hidden_sizes=(32,)).save(tmp_path / "other")
    (path / "model.safetensors").write_bytes((other / "model.safetensors").read_bytes())
    with pytest.raises(ValueError, match="do not match the autoregressive architecture: shape of"):
        stochact.load_policy(path)
    independent = stochact.make_policy("independent", OBS, ACT).save(tmp_path / "independent")
    (path / "model.safetensors").write_bytes((independent / "model.safetensors").read_bytes())
    with pytest.raises(ValueError, match="missing"):
        stochact.load_policy(path)


def test_missing_and_garbled_checkpoints(tmp_path, saved):
    with pytest.raises(FileNotFoundError, match="missing"):
        stochact.load_policy(tmp_path / "nowhere")
    _, path = saved
    (path / "policy.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        stochact.load_policy(path)


def test_wrong_observations_are_rejected(saved):
    policy, _ = saved
    with pytest.raises(ValueError, match=r"shape \(batch, 3\)"):
        policy.sample(np.zeros(4, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        policy.sample(np.full((2, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match="must be an array"):
        policy.sample({"x": np.zeros((1, 3))})


def test_training_rejects_actions_outside_the_space(saved):
    policy, _ = saved
    demos = stochact.Demonstrations(np.zeros((4, 3), np.float32), np.array([[0, 1], [2, 2], [1, 3], [0, 0]]))
    with pytest.raises(ValueError, match="value 3"):
        stochact.train(policy, demos, steps=1, progress=False)


def test_demonstrations_reject_mismatched_lengths():
    with pytest.raises(ValueError, match="disagree on the number of samples"):
        stochact.Demonstrations(np.zeros((4, 3)), np.zeros((5, 2)))


def test_save_does_not_leave_partial_files_on_failure(saved, monkeypatch):
    policy, path = saved
    before = (path / "model.safetensors").read_bytes()
    import safetensors.torch

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(safetensors.torch, "save_file", fail)
    with pytest.raises(OSError, match="disk full"):
        policy.save(path)
    assert (path / "model.safetensors").read_bytes() == before
    assert sorted(p.name for p in path.iterdir()) == ["model.safetensors", "policy.json"]


def test_cpu_generator_drives_sampling_reproducibly(saved):
    policy, _ = saved
    obs = np.zeros((50, 3), np.float32)
    first = policy.sample(obs, generator=torch.Generator().manual_seed(5))
    second = policy.sample(obs, generator=torch.Generator().manual_seed(5))
    third = policy.sample(obs, generator=torch.Generator().manual_seed(6))
    np.testing.assert_array_equal(first, second)
    assert not np.array_equal(first, third)


def test_an_absurd_config_is_refused_before_anything_is_allocated(saved):
    _, path = saved
    config = json.loads((path / "policy.json").read_text())
    for hidden, match in (([100000, 100000], "hidden_sizes must be"), ([65536] * 8, "parameters, more than")):
        config["policy"]["head"]["hidden_sizes"] = hidden
        (path / "policy.json").write_text(json.dumps(config))
        with pytest.raises(ValueError, match=match) as caught:
            stochact.load_policy(path)
        assert "\n" not in str(caught.value)


def test_a_checkpoint_of_the_earlier_format_is_refused_in_one_line_naming_the_version_that_reads_it(saved):
    _, path = saved
    config = json.loads((path / "policy.json").read_text())
    config["format"] = "stochact-policy/1"
    (path / "policy.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match=r"stochact-policy/1 checkpoint.*retrain it with `stochact train`.*stochact 0\.1\.0"):
        stochact.load_policy(path)


def test_an_option_name_owned_by_two_configs_is_refused(monkeypatch):
    from stochact.model import config
    from stochact.model.chunking import ChunkConfig

    shared = dataclasses.make_dataclass("SharedChunkConfig", [("hidden_sizes", tuple, (8,))], bases=(ChunkConfig,))
    monkeypatch.setattr(config, "ChunkConfig", shared)
    with pytest.raises(TypeError, match="'hidden_sizes' is a field of both the chunking and the head config"):
        stochact.make_policy("autoregressive", OBS, ACT, hidden_sizes=(16,))


def test_a_header_that_lies_about_a_shape_and_non_finite_weights_are_named(saved):
    import safetensors.torch

    policy, path = saved
    weights = path / "model.safetensors"
    tensors = {name: t.clone() for name, t in policy.state_dict().items()}
    name = next(k for k, t in tensors.items() if t.is_floating_point() and t.ndim == 2 and t.numel())
    safetensors.torch.save_file({**tensors, name: torch.zeros(10**4, 10**3)}, weights)
    with pytest.raises(ValueError, match=f"shape of {name} is \\(10000, 1000\\)"):
        stochact.load_policy(path)
    tensors[name][0, 0] = float("nan")
    safetensors.torch.save_file(tensors, weights)
    with pytest.raises(ValueError, match=f"{name} holds NaN or infinite values"):
        stochact.load_policy(path)


@pytest.mark.parametrize("name, value, match", [
    ("encoder.obs_std", 0.0, "encoder.obs_std holds 0; a std must be positive"),
    ("encoder.obs_std", -2.0, "a std must be positive"),
    ("encoder.trunk.0.weight", 3e38, "NaN or infinite features"),
    ("encoder.obs_mean", 3e38, "NaN or infinite features"),
])
def test_finite_but_useless_weights_are_refused_at_load(saved, name, value, match):
    import safetensors.torch

    policy, path = saved
    tensors = {key: t.clone() for key, t in policy.state_dict().items()}
    tensors[name].fill_(value)
    safetensors.torch.save_file(tensors, path / "model.safetensors")
    with pytest.raises(ValueError, match=match) as caught:
        stochact.load_policy(path)
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)


@pytest.mark.parametrize("options, match", [
    ({"hidden_sizes": "256"}, "hidden_sizes must be tuple\\[int, ...\\].*got '256'"),
    ({"hidden_sizes": ()}, "hidden_sizes must be a non-empty list"),
    ({"hidden_sizes": (16.0,)}, "hidden_sizes must be"),
    ({"trunk_sizes": "64"}, "trunk_sizes must be"),
    ({"feature_dim": "128"}, "feature_dim must be int"),
    ({"min_obs_std": float("nan")}, "min_obs_std must be float"),
    ({"cnn": "resnet"}, "cnn must be Literal"),
])
def test_policy_options_of_the_wrong_type_are_named(options, match):
    with pytest.raises(ValueError, match=match) as caught:
        stochact.make_policy("autoregressive", OBS, ACT, **options)
    assert "\n" not in str(caught.value)


def test_layer_sizes_are_checked_where_the_configs_are_built():
    from stochact.model.encoders import EncoderConfig
    from stochact.model.heads.base import HeadConfig

    with pytest.raises(ValueError, match="hidden_sizes must be a non-empty list of positive whole numbers .*got '256'"):
        HeadConfig(hidden_sizes="256")
    with pytest.raises(ValueError, match="got \\[\\]"):
        HeadConfig(hidden_sizes=[])
    assert EncoderConfig(trunk_sizes=[]).trunk_sizes == ()  # no trunk: the feature layer reads the inputs directly
    assert HeadConfig(hidden_sizes=[np.int64(8)]).hidden_sizes == (8,)


def test_demonstrations_too_extreme_to_standardise_are_named():
    policy = stochact.make_policy("autoregressive", OBS, ACT, hidden_sizes=(16,))
    observations = torch.zeros(4, 3)
    observations[:, 1] = torch.tensor([3e38, -3e38, 3e38, 3e38])
    with pytest.raises(ValueError, match="vector observation entry 1 cannot be standardised \\(largest magnitude 3e\\+38\\)"):
        policy.fit_normalization({None: observations}, torch.zeros(4, 2))


@pytest.mark.parametrize("keyboard", [True, False], ids=["keyboard_values", "smooth_values"])
@pytest.mark.parametrize("method", stochact.methods())
def test_every_choice_is_settled_before_the_build_and_training_changes_no_config(method, keyboard, tmp_path):
    box = spaces.Box(0.0, 1.0, (2,), np.float32)
    if method == "joint":
        box = spaces.MultiDiscrete([3, 2])  # the joint head takes categorical actions only
    rng = np.random.default_rng(0)
    if isinstance(box, spaces.MultiDiscrete):
        actions = rng.integers(0, box.nvec, size=(64, 2))
    else:
        actions = (rng.choice([0.0, 0.5, 1.0], (64, 2)) if keyboard else rng.uniform(0, 1, (64, 2))).astype(np.float32)
    demos = stochact.Demonstrations(rng.uniform(-1, 1, (64, 3)).astype(np.float32), actions)
    policy = stochact.make_policy(method, OBS, box, demonstrations=demos, hidden_sizes=(16,))
    settled = json.dumps(dataclasses.asdict(policy.config))
    assert '"auto"' not in settled  # what "auto" stood for is written down
    stochact.train(policy, demos, steps=2, batch_size=16, progress=False)
    assert json.dumps(dataclasses.asdict(policy.config)) == settled
    loaded = stochact.load_policy(policy.save(tmp_path / "policy"))
    assert loaded.config == policy.config

import numpy as np
import pytest
from gymnasium import spaces

from stochact.model.spaces import ActionSpec, ObservationSpec, space_from_json, space_to_json

ACTION_SPACES = {
    "discrete": spaces.Discrete(4, start=-1),
    "multidiscrete": spaces.MultiDiscrete([3, 3, 3, 2]),
    "multibinary": spaces.MultiBinary(3),
    "box": spaces.Box(np.array([0.0, -1.0], np.float32), np.array([1.0, 1.0], np.float32)),
    "mixed": spaces.Tuple([spaces.MultiDiscrete([3, 2]), spaces.Box(0.0, 1.0, (1,), np.float32)]),
}


@pytest.mark.parametrize("name", ACTION_SPACES)
def test_actions_round_trip_through_model_layout(name):
    space = ACTION_SPACES[name]
    space.seed(0)
    spec = ActionSpec(space)
    samples = [space.sample() for _ in range(16)]
    if isinstance(space, spaces.Tuple):
        batch = np.array([np.concatenate([np.ravel(part) for part in s]) for s in samples], dtype=np.float32)
    else:
        batch = np.stack(samples)
    model = spec.to_model(batch)
    assert model.shape == (16, len(spec))
    back = spec.from_model(model)
    np.testing.assert_allclose(np.asarray(back, dtype=np.float64), batch.astype(np.float64), atol=1e-6)


def test_mixed_action_has_one_kind_per_dimension_and_unflattens():
    spec = ActionSpec(ACTION_SPACES["mixed"])
    assert [d.kind for d in spec.dims] == ["categorical", "categorical", "continuous"]
    action = spec.unflatten(np.array([2.0, 1.0, 0.25], np.float32))
    assert ACTION_SPACES["mixed"].contains(action)


def test_discrete_start_is_an_offset():
    spec = ActionSpec(spaces.Discrete(4, start=-1))
    np.testing.assert_array_equal(spec.to_model(np.array([-1, 2])), [[0.0], [3.0]])


@pytest.mark.parametrize(
    "actions, message",
    [
        (np.array([[3, 0, 0, 0]]), "outside its categories"),
        (np.array([[0, 0, 0]]), "shape"),
        (np.array([[0.5, 0, 0, 0]]), "outside its categories"),
        (np.array([[np.nan, 0, 0, 0]]), "NaN"),
    ],
)
def test_bad_categorical_actions_are_rejected(actions, message):
    with pytest.raises(ValueError, match=message):
        ActionSpec(ACTION_SPACES["multidiscrete"]).to_model(actions)


def test_box_action_outside_bounds_is_rejected():
    with pytest.raises(ValueError, match="outside its bounds"):
        ActionSpec(ACTION_SPACES["box"]).to_model(np.array([[1.5, 0.0]]))


def test_unsupported_spaces_are_named():
    with pytest.raises(ValueError, match="unsupported action space"):
        ActionSpec(spaces.Text(5))
    with pytest.raises(ValueError, match="unsupported observation space"):
        ObservationSpec(spaces.Discrete(3))


def test_dict_observation_fields_and_validation():
    space = spaces.Dict(
        {
            "image": spaces.Box(0, 255, (8, 8, 3), np.uint8),
            "ee_pos": spaces.Box(-1, 1, (3,), np.float32),
            "gripper": spaces.Box(0, 1, (1,), np.float32),
        }
    )
    spec = ObservationSpec(space)
    assert {f.key: f.kind for f in spec.fields} == {"image": "image", "ee_pos": "vector", "gripper": "vector"}
    good = {"image": np.zeros((2, 8, 8, 3), np.uint8), "ee_pos": np.zeros((2, 3)), "gripper": np.zeros((2, 1))}
    assert spec.batch(good)["ee_pos"].dtype == np.float32
    with pytest.raises(ValueError, match="missing keys"):
        spec.batch({"image": good["image"]})
    with pytest.raises(ValueError, match="must be uint8"):
        spec.batch({**good, "image": good["image"].astype(np.float32)})
    with pytest.raises(ValueError, match="shape"):
        spec.batch({**good, "ee_pos": np.zeros((2, 4))})
    with pytest.raises(ValueError, match="NaN"):
        spec.batch({**good, "gripper": np.full((2, 1), np.nan)})
    with pytest.raises(ValueError, match="batch size"):
        spec.batch({**good, "gripper": np.zeros((3, 1))})


@pytest.mark.parametrize(
    "space",
    [
        *ACTION_SPACES.values(),
        spaces.Dict({"image": spaces.Box(0, 255, (4, 4, 3), np.uint8), "state": spaces.Box(-1, 1, (2,), np.float64)}),
    ],
)
def test_space_json_round_trip(space):
    rebuilt = space_from_json(space_to_json(space))
    assert rebuilt == space

import numpy as np
import pytest

from dagger_lightning.actions import ActionSet


@pytest.mark.parametrize("mode", ["factorised", "steering-only"])
def test_labels_round_trip(mode):
    actions = ActionSet(mode=mode, steering_buckets=11)
    labels = np.stack(np.meshgrid(np.arange(11), np.arange(3)), -1).reshape(-1, 2)[:, : len(actions.head_sizes)]
    np.testing.assert_array_equal(actions.encode(actions.decode(labels)), labels)


def test_expert_actions_map_to_the_nearest_class():
    actions = ActionSet(steering_buckets=11, gas=0.5, brake=0.4)
    encoded = actions.encode(np.array([[0.03, 1.0, 0.0], [-0.95, 0.0, 0.3], [0.55, 0.05, 0.0]]))
    np.testing.assert_array_equal(encoded, [[5, 1], [0, 2], [8, 0]])
    decoded = actions.decode(encoded)
    np.testing.assert_allclose(decoded, [[0.0, 0.5, 0.0], [-1.0, 0.0, 0.4], [0.6, 0.0, 0.0]], atol=1e-6)


def test_steering_only_leaves_pedals_to_cruise_control():
    actions = ActionSet(mode="steering-only")
    assert actions.head_sizes == (11,) and not actions.predicts_pedals
    assert np.all(actions.quantise(np.array([[0.2, 1.0, 0.0]]))[:, 1:] == 0)


def test_bad_action_set():
    with pytest.raises(ValueError, match="valid modes: factorised, steering-only"):
        ActionSet(mode="joint")
    with pytest.raises(ValueError, match="steering_buckets"):
        ActionSet(steering_buckets=1)


@pytest.mark.parametrize("gas", [0.05, 0.1, 0.2, 0.5, 1.0])
@pytest.mark.parametrize("brake", [0.05, 0.4, 1.0])
@pytest.mark.parametrize("buckets,limit", [(2, 1.0), (11, 1.0), (20, 0.5), (41, 0.3)])
def test_every_accepted_action_set_round_trips(gas, brake, buckets, limit):
    # Gas at or below the coasting threshold used to decode a gas class that encoded back to coast.
    actions = ActionSet(steering_buckets=buckets, steer_limit=limit, gas=gas, brake=brake)
    labels = np.stack(np.meshgrid(np.arange(buckets), np.arange(3)), -1).reshape(-1, 2)
    np.testing.assert_array_equal(actions.encode(actions.decode(labels)), labels)


@pytest.mark.parametrize("buckets", [3, 10, 11, 20])
def test_steering_midpoints_round_symmetrically(buckets):
    # Midway between two buckets goes to the one nearer straight ahead on both sides
    # (-0.1 used to go to -0.2 and +0.1 to 0 with 11 buckets).
    actions = ActionSet(steering_buckets=buckets)
    values = actions.steering_values
    midpoints = (values[1:] + values[:-1]) / 2
    midpoints = midpoints[np.abs(midpoints) > 1e-12]  # zero itself has no mirror image
    steer = np.zeros((len(midpoints), 3))
    steer[:, 0] = midpoints
    right = actions.encode(steer)[:, 0]
    steer[:, 0] = -midpoints
    left = actions.encode(steer)[:, 0]
    np.testing.assert_array_equal(left, buckets - 1 - right)
    assert np.all(np.abs(values[right]) <= np.abs(midpoints) + 1e-12)


def test_several_gas_levels_are_classes_of_their_own():
    actions = ActionSet(steering_buckets=11, gas=[1.0, 0.5], brake=0.4)
    assert actions.gas == (0.5, 1.0) and actions.head_sizes == (11, 4)  # coast, gas 0.5, gas 1.0, brake
    encoded = actions.encode(np.array([[0.0, 0.05, 0.0], [0.0, 0.6, 0.0], [0.0, 0.9, 0.0], [0.0, 0.0, 0.1]]))
    assert encoded[:, 1].tolist() == [0, 1, 2, 3]
    np.testing.assert_allclose(actions.decode(encoded)[:, 1:], [[0, 0], [0.5, 0], [1.0, 0], [0, 0.4]])
    labels = np.stack(np.meshgrid(np.arange(11), np.arange(4)), -1).reshape(-1, 2)
    np.testing.assert_array_equal(actions.encode(actions.decode(labels)), labels)
    with pytest.raises(ValueError, match="gas must be a value in \\(0, 1\\] or a list of distinct ones"):
        ActionSet(gas=[0.5, 0.5])

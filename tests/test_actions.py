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

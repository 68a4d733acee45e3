import numpy as np
import pytest

from dagger_lightning.envs import make_env
from dagger_lightning.experts import ExpertConfig, PIDExpert


@pytest.mark.parametrize("seed", [1000, 1001])
def test_expert_completes_a_lap(seed):
    env = make_env("normal", render_observations=False)
    expert = PIDExpert()
    env.reset(seed=seed)
    total = 0.0
    while True:
        action = expert(env)
        assert action.dtype == np.float32 and env.action_space.contains(action)
        _, reward, terminated, truncated, info = env.step(action)
        total += reward
        if terminated or truncated:
            break
    assert info["lap_finished"]
    assert total > 900


def test_expert_is_a_function_of_the_state():
    env = make_env("normal", render_observations=False)
    env.reset(seed=5)
    for _ in range(60):
        env.step(PIDExpert()(env))
    # A fresh expert (no history) and a used one agree on the same state.
    used = PIDExpert()
    used(env)
    np.testing.assert_array_equal(used(env), PIDExpert()(env))


def test_bad_expert_config():
    with pytest.raises(ValueError, match="valid: pursuit, pid"):
        ExpertConfig(lateral="mpc")

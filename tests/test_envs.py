import gymnasium as gym
import numpy as np
import pytest

from dagger_lightning.envs import PALETTE_NAMES, PALETTES, check_palette, make_env

HUD_ROWS = slice(84, 96)  # DESIGN.md: the HUD bar occupies rows 84-95


def _drive(env, seed, steps, actions_seed=0):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(actions_seed)
    frames, rewards = [obs], []
    for _ in range(steps):
        action = rng.uniform([-1, 0, 0], [1, 1, 0.2]).astype(np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        frames.append(obs)
        rewards.append(reward)
        if terminated or truncated:
            break
    return np.stack(frames), np.array(rewards), np.array(env.unwrapped.track)


def test_normal_palette_matches_gymnasium_carracing():
    ours = _drive(make_env("normal"), seed=7, steps=120)
    theirs = _drive(gym.make("CarRacing-v3"), seed=7, steps=120)
    np.testing.assert_array_equal(ours[2], theirs[2])
    np.testing.assert_array_equal(ours[1], theirs[1])
    np.testing.assert_array_equal(ours[0], theirs[0])


@pytest.mark.parametrize("palette", ["green", "purple", "blue", "random"])
def test_palette_changes_road_pixels_only(palette):
    frames_n, rewards_n, track_n = _drive(make_env("normal"), seed=11, steps=80)
    frames_p, rewards_p, track_p = _drive(make_env(palette), seed=11, steps=80)
    np.testing.assert_array_equal(track_p, track_n)  # same seed, same track
    np.testing.assert_array_equal(rewards_p, rewards_n)  # same episode
    np.testing.assert_array_equal(frames_p[:, HUD_ROWS], frames_n[:, HUD_ROWS])
    assert (frames_p != frames_n).any(axis=-1).mean() > 0.05
    if palette != "random":
        # Grass and background keep gymnasium's colours: pixels whose whole 5x5
        # neighbourhood is grass or background in the normal frame are unchanged.
        frame = frames_n[-1][:84].astype(int)
        green = np.zeros(frame.shape[:2], dtype=bool)
        for colour in (PALETTES["normal"].grass, PALETTES["normal"].background):
            green |= np.abs(frame - np.array(colour)).max(axis=-1) <= 3
        windows = np.lib.stride_tricks.sliding_window_view(green, (5, 5))
        interior = np.zeros_like(green)
        interior[2:-2, 2:-2] = windows.all(axis=(-1, -2))
        assert interior.sum() > 500
        np.testing.assert_array_equal(frames_p[-1][:84][interior], frames_n[-1][:84][interior])


def test_random_palette_is_reproducible_and_varies_by_seed():
    env = make_env("random")
    env.reset(seed=3)
    first = env.unwrapped.road_color.copy()
    env.reset(seed=4)
    second = env.unwrapped.road_color.copy()
    env.reset(seed=3)
    np.testing.assert_array_equal(env.unwrapped.road_color, first)
    assert not np.array_equal(first, second)


def test_bad_palette_names_the_valid_ones():
    with pytest.raises(ValueError, match="valid palettes are: normal, green, purple, blue, random"):
        make_env("pink")
    assert check_palette("blue") == "blue"
    assert PALETTE_NAMES == ("normal", "green", "purple", "blue", "random")

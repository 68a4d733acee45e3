import gymnasium as gym
import numpy as np
import pytest

from dagger_lightning.envs import PALETTE_NAMES, PALETTES, TEST_PALETTES, check_palette, make_env
from dagger_lightning.envs.palettes import draw_random_colours, is_low_contrast

HUD_ROWS = slice(84, 96)  # docs/design.md: the HUD bar occupies rows 84-95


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


@pytest.mark.parametrize("palette", ["green", "purple", "blue", "random", "color", "color3", "lowcontrast"])
def test_palette_changes_road_pixels_only(palette):
    frames_n, rewards_n, track_n = _drive(make_env("normal"), seed=11, steps=80)
    frames_p, rewards_p, track_p = _drive(make_env(palette), seed=11, steps=80)
    np.testing.assert_array_equal(track_p, track_n)  # same seed, same track
    np.testing.assert_array_equal(rewards_p, rewards_n)  # same episode
    np.testing.assert_array_equal(frames_p[:, HUD_ROWS], frames_n[:, HUD_ROWS])
    assert (frames_p != frames_n).any(axis=-1).mean() > 0.05
    if palette in PALETTES:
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
    valid = "valid palettes are: normal, green, purple, blue, random, color, color3, lowcontrast"
    with pytest.raises(ValueError, match=valid):
        make_env("pink")
    with pytest.raises(ValueError, match="'pink'; valid palettes"):
        make_env(["normal", "pink"])
    assert check_palette("blue") == "blue"
    assert PALETTE_NAMES == ("normal", "green", "purple", "blue", "random", "color", "color3", "lowcontrast")
    assert TEST_PALETTES == PALETTE_NAMES[:-1]  # --palette all and the report's tables leave the training palette out


def test_low_contrast_is_random_restricted_to_a_road_near_its_background():
    rng = np.random.default_rng(0)
    draws = [draw_random_colours(rng) for _ in range(20000)]
    share = np.mean([is_low_contrast(road, background) for road, background, _ in draws])
    assert 0.17 < share < 0.22  # the comment's "about 1 draw in 5"
    env = make_env("lowcontrast")
    gaps, luminance_gaps = [], []
    for seed in range(60):
        _, info = env.reset(seed=seed)
        car = env.unwrapped
        assert is_low_contrast(car.road_color, car.bg_color) and info["palette"] == "lowcontrast"
        assert np.all((0 <= car.road_color) & (car.road_color < 210))  # gymnasium's own range
        grass_offset = car.grass_color - car.bg_color
        np.testing.assert_allclose(sorted(grass_offset), [0, 0, 20])  # and its grass
        gaps.append(info["colour_gap"])
        luminance_gaps.append(abs(np.dot([0.299, 0.587, 0.114], car.road_color - car.bg_color)))
    # Both conditions occur: near in every channel, and far in a channel yet near in luminance.
    assert min(gaps) < 30 and max(gaps) > 60
    assert all(gap < 60 or lum < 8 for gap, lum in zip(gaps, luminance_gaps))
    env.reset(seed=5)
    first = env.unwrapped.road_color.copy()
    env.reset(seed=6)
    env.reset(seed=5)
    np.testing.assert_array_equal(env.unwrapped.road_color, first)


@pytest.mark.parametrize("palette,channels", [("color", 1), ("color3", 3)])
def test_colour_shift_palettes_follow_the_published_definition(palette, channels):
    # CarRacingExtension: gym 0.x's colours (x 255) plus one shift from U(-0.2, 0.2),
    # a scalar (Color) or a 3-vector (Color3), added to road, background and grass, clipped.
    env = make_env(palette)
    base = PALETTES["normal"]
    shifts = []
    for seed in range(40):
        env.reset(seed=seed)
        car = env.unwrapped
        shift = car.road_color - np.array(base.road)
        assert np.all(np.abs(shift) <= 0.2 * 255)
        assert len(set(np.round(shift, 9))) == (1 if channels == 1 else 3)
        np.testing.assert_allclose(car.bg_color, np.clip(np.array(base.background) + shift, 0, 255))
        np.testing.assert_allclose(car.grass_color, np.clip(np.array(base.grass) + shift, 0, 255))
        shifts.append(shift[0])
    assert min(shifts) < -0.1 * 255 and max(shifts) > 0.1 * 255  # spread over the interval
    env.reset(seed=3)
    first = env.unwrapped.road_color.copy()
    env.reset(seed=4)
    env.reset(seed=3)
    np.testing.assert_array_equal(env.unwrapped.road_color, first)


def test_a_mixture_draws_each_episodes_palette_from_its_seed():
    env = make_env(["normal", "random", "purple"])
    drawn = {seed: env.reset(seed=seed)[1]["palette"] for seed in range(30)}
    assert set(drawn.values()) == {"normal", "random", "purple"}
    for seed in (12, 3, 29, 3):  # the same whatever ran before: a resumed round draws the same
        _, info = env.reset(seed=seed)
        assert info["palette"] == drawn[seed]
        single = make_env(info["palette"])
        single.reset(seed=seed)
        np.testing.assert_array_equal(env.unwrapped.road_color, single.unwrapped.road_color)
        np.testing.assert_array_equal(env.unwrapped.bg_color, single.unwrapped.bg_color)
    # A reset option drives one episode on another palette; the next goes back to the mixture.
    _, info = env.reset(seed=12, options={"palette": "blue"})
    assert info["palette"] == "blue" and tuple(env.unwrapped.road_color) == PALETTES["blue"].road
    assert env.reset(seed=12)[1]["palette"] == drawn[12]


def test_a_palette_named_twice_in_a_mixture_is_drawn_twice_as_often():
    env = make_env(["normal", "random", "random"])
    drawn = [env.reset(seed=seed)[1]["palette"] for seed in range(300)]
    assert 180 <= drawn.count("random") <= 220 and drawn.count("normal") == 300 - drawn.count("random")
    assert [env.reset(seed=seed)[1]["palette"] for seed in (7, 250)] == [drawn[7], drawn[250]]


def test_reset_reports_how_far_road_and_background_are_apart():
    env = make_env("random")
    for seed in range(5):
        _, info = env.reset(seed=seed)
        car = env.unwrapped
        assert info["colour_gap"] == pytest.approx(np.abs(car.road_color - car.bg_color).max())
    assert make_env("normal").reset(seed=0)[1]["colour_gap"] == 102.0

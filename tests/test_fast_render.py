"""The fast renderer draws gymnasium's pixels exactly, over whole episodes, on every palette."""

import numpy as np
import pytest

from dagger_lightning.envs import PALETTE_NAMES, make_env
from dagger_lightning.experts import PIDExpert


@pytest.mark.parametrize("palette", PALETTE_NAMES)
def test_whole_episode_is_bit_identical(palette):
    seed = 40 + PALETTE_NAMES.index(palette)
    reference, fast = make_env(palette, renderer="gymnasium"), make_env(palette, renderer="fast")
    obs_ref, _ = reference.reset(seed=seed)
    obs_fast, _ = fast.reset(seed=seed)
    np.testing.assert_array_equal(obs_fast, obs_ref)
    expert, rng = PIDExpert(), np.random.default_rng(seed)
    for step in range(1000):
        action = expert(reference)
        if step % 250 > 180:  # leave the road now and then: grass, borders, recoloured tiles
            action = action + rng.normal(0, 0.6, 3)
        action = np.clip(action, [-1, 0, 0], [1, 1, 1]).astype(np.float32)
        obs_ref, r_ref, term_ref, trunc_ref, _ = reference.step(action)
        obs_fast, r_fast, term_fast, trunc_fast, _ = fast.step(action)
        assert np.array_equal(obs_fast, obs_ref), f"frame {step} differs"
        assert (r_fast, term_fast, trunc_fast) == (r_ref, term_ref, trunc_ref)
        if term_ref or trunc_ref:
            break


def test_rgb_array_video_frames_are_identical():
    reference = make_env("normal", renderer="gymnasium", render_mode="rgb_array")
    fast = make_env("normal", renderer="fast", render_mode="rgb_array")
    reference.reset(seed=3)
    fast.reset(seed=3)
    for _ in range(60):
        action = np.array([0.3, 0.5, 0.0], dtype=np.float32)
        reference.step(action)
        fast.step(action)
    np.testing.assert_array_equal(fast.render(), reference.render())


def test_unknown_renderer():
    with pytest.raises(ValueError, match="valid renderers: fast, gymnasium"):
        make_env("normal", renderer="opengl")


def test_unsupported_surface_falls_back_to_gymnasium(monkeypatch):
    """On a display whose surfaces the rasteriser cannot draw on, frames still match, with a warning."""
    from dagger_lightning.envs import raster

    monkeypatch.setattr(raster, "supports_surface", lambda surface: False)
    reference, fast = make_env("normal", renderer="gymnasium"), make_env("normal", renderer="fast")
    reference.reset(seed=5)
    with pytest.warns(UserWarning, match="gymnasium's renderer is used"):
        fast.reset(seed=5)
    for _ in range(30):
        action = np.array([0.2, 0.6, 0.0], dtype=np.float32)
        np.testing.assert_array_equal(fast.step(action)[0], reference.step(action)[0])


def test_car_polygons_are_gymnasiums(monkeypatch):
    """The vectorised car transform gives exactly the polygons Car.draw hands pygame, in order."""
    import pygame

    calls = []
    monkeypatch.setattr(pygame.draw, "polygon", lambda surface, color, points: calls.append((list(color), points)))
    env = make_env("normal", renderer="fast")
    env.reset(seed=9)
    car_racing, rng = env.unwrapped, np.random.default_rng(9)
    for step in range(400):
        action = np.array([np.sin(step / 15), 0.6 if step % 90 < 60 else 0.0, 0.8 if step % 90 > 75 else 0.0])
        env.step((action + rng.normal(0, 0.2, 3)).clip([-1, 0, 0], 1).astype(np.float32))
        angle, zoom, translation = 0.3 + step * 0.01, 16.2, (500.5, 200.25)
        calls.clear()
        car_racing.car.draw(None, zoom, translation, angle, False)
        expected = [(color, [tuple(p) for p in points]) for color, points in calls]
        assert len(expected) >= 8  # four wheels and four hull parts, at least
        colors, points, ends = car_racing._car_polygons(zoom, translation, angle)
        split = np.split(points, ends[:-1])
        polygons = [(list(color), [tuple(p) for p in part.tolist()]) for color, part in zip(colors, split)]
        assert polygons == expected, f"step {step}"

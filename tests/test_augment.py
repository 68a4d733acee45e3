"""Training-only augmentations: shapes and dtype kept, pixels changed in training, no-ops in evaluation."""

import numpy as np
import pytest
import torch

from dagger_lightning.envs import make_env
from dagger_lightning.models import FeedForwardPolicy
from dagger_lightning.models.base import _FRAME_MIN_STD, _area_resize, _standardised, playfield_mask
from dagger_lightning.models.components.augment import AUGMENTATIONS, RandomConvolution, build_augmentation


def _batch(n=16):
    generator = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (n, 96, 96, 3), dtype=torch.uint8, generator=generator)
    return {"frames": frames, "labels": torch.zeros(n, 2, dtype=torch.int64)}


@pytest.mark.parametrize("name", list(AUGMENTATIONS))
def test_each_augmentation_keeps_shape_and_dtype_and_changes_pixels(name):
    torch.manual_seed(0)
    frames = torch.rand(16, 3, 96, 96)
    out = build_augmentation([name])(frames)
    assert out.shape == frames.shape and out.dtype == frames.dtype
    assert out.min() >= 0.0 and out.max() <= 1.0
    changed = (out - frames).abs().amax(dim=(1, 2, 3)) > 1e-3
    assert changed.any()  # each draws per frame: some frames change (and some may stay clean)


@pytest.mark.parametrize("name", list(AUGMENTATIONS))
def test_augmentation_runs_in_training_only(name):
    policy = FeedForwardPolicy(augment=[name, "shift"] if name != "shift" else [name])
    batch = _batch()
    clean = policy.batch_frames(batch, "val")
    torch.manual_seed(1)
    assert torch.equal(policy.batch_frames(batch, "val"), clean)  # validation: untouched
    trained = policy.batch_frames(batch, "train")  # augmented at the model's input size
    resized = torch.nn.functional.interpolate(clean, size=(48, 48), mode="area")
    assert trained.shape == resized.shape and trained.dtype == clean.dtype and not torch.equal(trained, resized)
    policy.eval()
    with torch.no_grad():  # act/forward never augment: two calls, the same logits
        first = [t.clone() for t in policy(batch["frames"])]
        second = policy(batch["frames"])
    assert all(torch.equal(a, b) for a, b in zip(first, second))


def test_training_draws_depend_on_the_run_seed_and_view_not_on_the_global_generator():
    policy = FeedForwardPolicy(augment=["jitter", "netrand", "shift"], jitter=0.2)
    clean = policy.unit_frames(_batch()["frames"], resize=True)
    torch.manual_seed(1)
    first = policy.augment(clean)
    after = torch.get_rng_state()
    torch.manual_seed(2)  # whatever ran before (a resume, a validation, a loader) does not matter
    assert torch.equal(policy.augment(clean), first)
    torch.manual_seed(1)
    policy.augment(clean)
    assert torch.equal(torch.get_rng_state(), after)  # and the global generator is left as it was
    assert not torch.equal(policy.augment(clean, view=1), first)  # the consistency loss's second view
    policy.augmentation_seed = 1
    assert not torch.equal(policy.augment(clean), first)


def test_unknown_or_repeated_augmentation_is_refused_in_one_sentence():
    with pytest.raises(ValueError, match="'cutout'; valid augmentations: jitter, grayscale, netrand, shift"):
        FeedForwardPolicy(augment=["cutout"])
    with pytest.raises(ValueError, match="names one twice"):
        FeedForwardPolicy(augment=["netrand", "netrand"])


def test_random_convolution_draws_a_new_filter_each_batch():
    frames = torch.rand(8, 3, 32, 32)
    netrand = build_augmentation(["netrand"])
    torch.manual_seed(0)
    first = netrand(frames)
    second = netrand(frames)
    assert not torch.equal(first, second)


def test_frame_normalisation_is_invariant_to_a_colour_shift_and_scale():
    policy = FeedForwardPolicy(normalize="frame")
    ramp = torch.linspace(0.1, 0.6, 96)  # smooth, so resizing keeps its spread above the std clamp
    frames = ramp.view(1, 1, 1, 96) * torch.tensor([1.0, 1.2, 1.5]).view(1, 3, 1, 1) + ramp.view(1, 1, 96, 1) * 0.3
    shifted = frames * torch.tensor([0.9, 1.1, 1.0]).view(1, 3, 1, 1) + 0.1
    torch.testing.assert_close(policy.preprocess(frames), policy.preprocess(shifted), atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="valid: fixed, frame"):
        FeedForwardPolicy(normalize="imagenet")


def test_frame_standardisation_is_the_mean_and_std_form_with_the_std_clamped():
    frames = torch.rand(4, 3, 48, 48, generator=torch.Generator().manual_seed(0))
    frames[1, 2] = 0.25 + 0.01 * frames[1, 2]  # a channel below the clamp: divided by it, not by its std
    mean, std = frames.mean(dim=(2, 3), keepdim=True), frames.std(dim=(2, 3), keepdim=True)
    expected = (frames - mean) / std.clamp_min(_FRAME_MIN_STD)
    torch.testing.assert_close(_standardised(frames.clone()), expected, atol=1e-6, rtol=1e-5)
    assert std[1, 2].item() < _FRAME_MIN_STD < std[0, 0].item()
    frames.requires_grad_()
    _standardised(frames).sum().backward()  # nothing saved for the backward pass is overwritten
    assert torch.isfinite(frames.grad).all()


def test_consistency_loss_is_the_cosine_distance_of_two_views_features():
    torch.manual_seed(0)
    policy = FeedForwardPolicy(augment=["netrand"], consistency=0.5)
    batch = _batch(8)
    clean = policy.unit_frames(batch["frames"], resize=True)
    first, second = policy.augment(clean), policy.augment(clean, view=1)
    assert not torch.equal(first, second)  # two draws of the augmentations, one per view
    logits, distance = policy._two_views(first, second)
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(logits, policy(first)))  # the first view's logits
    a, b = policy.features(policy.preprocess(first)), policy.features(policy.preprocess(second))
    assert distance > 0 and torch.isclose(distance, (1 - torch.nn.functional.cosine_similarity(a, b)).mean())
    assert policy._two_views(first, first.clone())[1].abs() < 1e-5  # one view twice: nothing to pull together
    views = iter([first, second])  # the training loss adds the weighted distance to the cross-entropy
    policy.augment = lambda frames, view=0: next(views)
    policy.log = lambda *args, **kwargs: None
    cross_entropy = sum(torch.nn.functional.cross_entropy(h, batch["labels"][:, i]) for i, h in enumerate(logits))
    assert torch.isclose(policy.model_step(batch, "train"), cross_entropy + 0.5 * distance, atol=1e-5)


def test_consistency_needs_an_augmentation_and_one_head():
    for kwargs in ({"consistency": 0.5}, {"consistency": 0.5, "augment": ["shift"], "ensemble": 2},
                   {"consistency": -1.0, "augment": ["shift"]}):  # fmt: skip
        with pytest.raises(ValueError, match="consistency must be >= 0, and above 0 it needs an augmentation"):
            FeedForwardPolicy(**kwargs)
    assert FeedForwardPolicy(consistency=0.5, jitter=0.2).hparams.consistency == 0.5


def test_test_draws_act_on_the_mean_over_random_convolutions():
    policy = FeedForwardPolicy(augment=["netrand"]).eval()
    frames = _batch(4)["frames"]
    plain = policy.act(frames.numpy())
    policy.test_draws = 3
    torch.manual_seed(0)
    drawn = policy.act(frames.numpy())
    torch.manual_seed(0)  # the same three draws, by hand
    x = torch.nn.functional.interpolate(frames.permute(0, 3, 1, 2).float() / 255, size=(48, 48), mode="area")
    convolve = RandomConvolution(p=1.0)
    views = [convolve(x) for _ in range(3)]
    with torch.no_grad():
        mean = [torch.stack([policy(v)[i].log_softmax(dim=1) for v in views]).mean(dim=0) for i in range(2)]
    np.testing.assert_allclose(drawn, policy._actions(mean), atol=1e-5)
    assert drawn.shape == plain.shape and not np.allclose(drawn, plain)


def _standardised_by(frames: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """The playfield standardisation written out: statistics over the ``keep`` pixels only."""
    kept = frames[:, :, keep]
    mean, std = kept.mean(dim=2)[..., None, None], kept.std(dim=2)[..., None, None]
    return (frames - mean) / std.clamp_min(_FRAME_MIN_STD)


def test_playfield_standardisation_takes_its_statistics_without_the_hud_and_the_car():
    frames = torch.rand(4, 3, 48, 48, generator=torch.Generator().manual_seed(0))
    keep = playfield_mask(48).bool()
    torch.testing.assert_close(_standardised(frames, playfield=True), _standardised_by(frames, keep))
    repainted = frames.clone()
    repainted[:, :, ~keep] = torch.rand(4, 3, int((~keep).sum()))  # another HUD reading and car
    torch.testing.assert_close(
        _standardised(repainted, playfield=True)[:, :, keep], _standardised(frames, playfield=True)[:, :, keep]
    )
    assert not torch.allclose(_standardised(repainted)[:, :, keep], _standardised(frames)[:, :, keep])
    frames.requires_grad_()
    _standardised(frames, playfield=True).sum().backward()
    assert torch.isfinite(frames.grad).all()


@pytest.mark.parametrize("size", [48, 64, 96])
def test_playfield_mask_covers_carracings_hud_and_car(size):
    env = make_env("normal")
    env.reset(seed=5)
    for _ in range(60):  # past the opening zoom, standing still
        frame, *_ = env.step(np.zeros(3, dtype=np.float32))
    normal = torch.from_numpy(frame).permute(2, 0, 1)[None].float()
    pixels = _area_resize(normal / 255, size)[0] * 255
    red, green, blue = pixels
    keep = playfield_mask(size).bool()
    # gymnasium's HUD is a black strip under the road view; the car is red (204, 0, 0) on grey and green
    hud = (pixels.amax(dim=0) < 1).float().mean(dim=1) > 0.5
    assert torch.equal(hud, (~keep).all(dim=1))  # the mask drops the HUD's rows, and only those whole
    view = keep[~hud]
    car = ((red > green + 30) & (red > blue + 30))[~hud]
    assert car.any() and not car[view].any()
    assert (~view).float().mean() < 0.02  # a box about the car, no more

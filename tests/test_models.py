import numpy as np
import pytest
import torch

from dagger_lightning.models import ARCHITECTURES, AttentionPolicy, RecurrentAttentionPolicy, load_policy
from dagger_lightning.models.base import steering_read_as

torch.set_num_threads(min(2, torch.get_num_threads()))  # 1 under `make test`'s workers (conftest.py)
NAMES = list(ARCHITECTURES)
STEPS = 400  # the bound on optimisation steps for memorising 256 frames


def _frames(n, seed=0):
    return torch.from_numpy(np.random.default_rng(seed).integers(0, 255, (n, 96, 96, 3), dtype=np.uint8))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("mode", ["factorised", "steering-only"])
def test_shapes_and_act_inside_the_action_box(name, mode):
    policy = ARCHITECTURES[name](action_mode=mode)
    out = policy(_frames(4))
    assert isinstance(out, list)  # one output type for every policy
    if name == "pilotnet":
        assert [o.shape for o in out] == [(4, 3 if mode == "factorised" else 1)]
    else:
        assert [o.shape for o in out] == [(4, k) for k in policy.action_set.head_sizes]
    actions = policy.act(_frames(4).numpy())
    assert actions.shape == (4, 3) and actions.dtype == np.float32
    assert np.all(actions[:, 0] >= -1) and np.all(actions[:, 0] <= 1)
    assert np.all(actions[:, 1:] >= 0) and np.all(actions[:, 1:] <= 1)


def _batch(policy, n=256, seed=0):
    rng = np.random.default_rng(seed)
    labels = np.stack([rng.integers(0, k, n) for k in policy.action_set.head_sizes], axis=1)
    actions = policy.action_set.decode(labels)
    return {
        "frames": _frames(n, seed),
        "labels": torch.from_numpy(labels),
        "actions": torch.from_numpy(actions),
    }


@pytest.mark.parametrize("name", NAMES)
def test_one_step_changes_every_parameter(name):
    policy = ARCHITECTURES[name]()
    before = {k: v.detach().clone() for k, v in policy.named_parameters()}
    optimiser = policy.configure_optimizers()
    policy.train()
    loss = policy.model_step(_batch(policy, 16), "train")
    loss.backward()
    optimiser.step()
    unchanged = [k for k, v in policy.named_parameters() if torch.equal(v, before[k])]
    assert unchanged == []


def test_the_optimiser_is_adamw_fused_and_steps_as_the_unfused_one():
    torch.manual_seed(0)
    policy = ARCHITECTURES["feedforward"](lr=3e-3, weight_decay=0.1)  # not AdamW's defaults
    reference = ARCHITECTURES["feedforward"](lr=3e-3, weight_decay=0.1)
    reference.load_state_dict(policy.state_dict())
    fused = policy.configure_optimizers()
    unfused = torch.optim.AdamW(reference.parameters(), lr=3e-3, weight_decay=0.1)
    assert fused.defaults["fused"] and not unfused.defaults["fused"]
    start = {name: v.detach().clone() for name, v in policy.named_parameters()}
    for _ in range(3):
        for a, b in zip(policy.parameters(), reference.parameters()):
            a.grad = torch.randn_like(a)
            b.grad = a.grad.clone()
        fused.step()
        unfused.step()
    for (name, a), b in zip(policy.named_parameters(), reference.parameters()):
        assert not torch.equal(a, start[name])  # three steps moved every weight
        torch.testing.assert_close(a, b, rtol=0, atol=1e-6)


def test_the_optimiser_is_not_fused_under_a_gradient_scaler():
    # 16-mixed on CUDA scales the loss; Lightning refuses to clip a fused optimiser's gradients there.
    import lightning as L
    from lightning.pytorch.plugins.precision import MixedPrecision

    trainer = L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False)
    policy = ARCHITECTURES["feedforward"]()
    policy.trainer = trainer
    assert policy.configure_optimizers().defaults["fused"]  # fp32: fused
    trainer.strategy.precision_plugin = MixedPrecision("16-mixed", "cpu", scaler=torch.amp.GradScaler("cpu"))
    assert policy.configure_optimizers().defaults["fused"] is None


# PilotNet needs ~325 of the 400 steps (about 35 s here, the suite's slowest model test): `make test-slow`.
FIT_NAMES = [pytest.param(n, marks=pytest.mark.slow) if n == "pilotnet" else n for n in NAMES]


@pytest.mark.parametrize("name", FIT_NAMES)
def test_fits_256_fixed_frames(name):
    torch.manual_seed(0)
    policy = ARCHITECTURES[name](lr=2e-3)
    batch = _batch(policy)
    optimiser = policy.configure_optimizers()
    policy.train()
    for step in range(STEPS):
        idx = torch.randperm(256)[:64]
        optimiser.zero_grad()
        policy.model_step({k: v[idx] for k, v in batch.items()}, "train").backward()
        optimiser.step()
        if step % 25 == 24:
            policy.eval()
            with torch.no_grad():
                if name == "pilotnet":  # regression: 95% of frames within 0.1 on every output
                    fit = ((policy(batch["frames"])[0] - batch["actions"]).abs().amax(1) < 0.1).float().mean() >= 0.95
                else:
                    preds = torch.stack([o.argmax(1) for o in policy(batch["frames"])], 1)
                    fit = (preds == batch["labels"]).float().mean() >= 0.95
            policy.train()
            if fit:
                return
    pytest.fail(f"{name} did not fit 256 frames in {STEPS} steps")


@pytest.mark.parametrize("cls", [AttentionPolicy, RecurrentAttentionPolicy])
def test_attention_maps_are_probabilities_on_the_input_grid(cls):
    maps = cls().attention_maps(_frames(3))
    assert maps.shape == (3, 2, 96, 96)
    assert maps.min() >= 0 and maps.max() <= 1


@pytest.mark.parametrize("name", NAMES)
def test_checkpoint_reloads_identical_logits(name, tmp_path):
    import lightning as L

    policy = ARCHITECTURES[name](steering_buckets=9)
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, max_epochs=0)
    trainer.strategy.connect(policy)
    path = tmp_path / "policy.ckpt"
    trainer.save_checkpoint(path)
    reloaded = load_policy(path)
    policy.eval()
    frames = _frames(2)
    with torch.no_grad():
        a, b = policy(frames), reloaded(frames)
    for x, y in zip(a, b, strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


@pytest.mark.parametrize(
    "name, kwargs, message",
    [
        ("feedforward", {"dropout": 1.5}, r"dropout must be in \[0, 1\), got 1.5"),
        ("recurrent", {"recurrent_steps": 0}, "recurrent_steps must be at least 1, got 0"),
        ("attention", {"init": "orthogonal"}, "Unknown init 'orthogonal'; valid: xavier, kaiming"),
        ("feedforward", {"steering_decode": "mode"}, "Unknown steering_decode 'mode'; valid: argmax, expected, local"),
        ("feedforward", {"class_weighting": "inverse"}, "Unknown class_weighting 'inverse'; valid: none, inverse-sqrt"),
        (
            "feedforward",
            {"class_weighting": "inverse-sqrt-pedal", "action_mode": "steering-only"},
            "class_weighting 'inverse-sqrt-pedal' weighs the pedal head, and action_mode 'steering-only' has none",
        ),
    ],
)
def test_bad_arguments(name, kwargs, message):
    with pytest.raises(ValueError, match=message):
        ARCHITECTURES[name](**kwargs)


@pytest.mark.parametrize("weighting", ["inverse-sqrt", "inverse-sqrt-pedal"])
def test_class_weights_follow_the_running_class_frequencies(weighting):
    policy = ARCHITECTURES["feedforward"](class_weighting=weighting)
    steer = torch.tensor([5] * 60 + [0] * 15)  # classes 5 and 0 at 4:1, the rest never seen
    pedal = torch.tensor([1] * 64 + [2] * 16)
    for _ in range(2000):  # the running counts (momentum 0.99) settle on the batch's counts
        steer_weights = policy._class_weights(0, steer, "train")
        pedal_weights = policy._class_weights(1, pedal, "train")
    assert pedal_weights[2] / pedal_weights[1] == pytest.approx(2.0, rel=1e-3)  # sqrt(64 / 16)
    assert pedal_weights.mean() == pytest.approx(1.0)
    if weighting == "inverse-sqrt-pedal":  # the steering head's classes count alike, and its counts stay put
        assert steer_weights is None
        torch.testing.assert_close(policy.class_counts_0, torch.ones(11))
    else:
        assert steer_weights[0] / steer_weights[5] == pytest.approx(2.0, rel=1e-3)
        assert steer_weights.mean() == pytest.approx(1.0)
    counts = policy.class_counts_1.clone()
    policy._class_weights(1, torch.zeros(80, dtype=torch.long), "val")  # validation reads the counts, never moves them
    torch.testing.assert_close(policy.class_counts_1, counts)


class _FixedLogits(torch.nn.Module):
    """Stands in for a policy's forward: the same logits for every frame."""

    def __init__(self, steer, pedal):
        super().__init__()
        self.steer, self.pedal = torch.tensor([steer]), torch.tensor([pedal])

    def forward(self, frames):
        n = len(frames)
        return [self.steer.expand(n, -1), self.pedal.expand(n, -1)]


@pytest.mark.parametrize(
    "decode, steer",
    [("argmax", 0.0), ("expected", 0.3 * -1.0 + 0.3 * 0.5), ("local", 0.3 * 0.5 / (0.4 + 0.3))],
)
def test_steering_decode_reads_the_steering_head_as_configured(decode, steer):
    policy = ARCHITECTURES["feedforward"](steering_buckets=5, steering_decode=decode)  # buckets -1 .. 1 by 0.5
    p = np.array([0.3, 0.0, 0.4, 0.3, 0.0])  # most likely straight ahead, then 0.5 right, and hard left far off
    logits = _FixedLogits(np.log(np.maximum(p, 1e-12)).tolist(), [0.0, 3.0, 0.0])  # pedal: gas
    policy.forward = logits.forward
    actions = policy.act(_frames(3).numpy())
    np.testing.assert_allclose(actions[:, 0], steer, atol=1e-6)
    np.testing.assert_array_equal(actions[:, 1:], [[0.5, 0.0]] * 3)  # the pedals stay the most likely class


def test_steering_read_as_switches_the_decode_inside_the_block_only():
    policy = ARCHITECTURES["feedforward"](steering_buckets=5)  # expected, the default
    p = np.array([0.3, 0.0, 0.4, 0.3, 0.0])
    policy.forward = _FixedLogits(np.log(np.maximum(p, 1e-12)).tolist(), [0.0, 3.0, 0.0]).forward
    frames = _frames(2).numpy()
    with steering_read_as(policy, "argmax"):
        np.testing.assert_allclose(policy.act(frames)[:, 0], 0.0)
    np.testing.assert_allclose(policy.act(frames)[:, 0], 0.3 * -1.0 + 0.3 * 0.5, atol=1e-6)
    with pytest.raises(RuntimeError), steering_read_as(policy, "local"):
        raise RuntimeError  # a rollout that fails leaves the policy's own decode in place
    assert policy.hparams.steering_decode == "expected"
    with steering_read_as(policy, None):
        assert policy.hparams.steering_decode == "expected"
    with pytest.raises(ValueError, match="Unknown steering decode 'mode'; valid: argmax, expected, local"):
        with steering_read_as(policy, "mode"):
            pass


def test_checkpoints_from_before_steering_decode_act_on_argmax(tmp_path):
    import lightning as L

    policy = ARCHITECTURES["feedforward"]()
    assert policy.hparams.steering_decode == "expected"  # new policies read between the buckets
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, max_epochs=0)
    trainer.strategy.connect(policy)
    path = tmp_path / "old.ckpt"
    trainer.save_checkpoint(path)
    checkpoint = torch.load(path, weights_only=True)
    del checkpoint["hyper_parameters"]["steering_decode"]
    torch.save(checkpoint, path)
    assert load_policy(path).hparams.steering_decode == "argmax"


def test_foreign_checkpoint_is_refused(tmp_path):
    path = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {}}, path)
    with pytest.raises(ValueError, match="not written by dagger_lightning"):
        load_policy(path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_policy(tmp_path / "missing.ckpt")


def test_attention_overlay_figure(tmp_path):
    from dagger_lightning.visuals import attention_figure

    frames = _frames(2)
    maps = AttentionPolicy().attention_maps(frames).numpy()
    path = attention_figure(frames.numpy(), maps, tmp_path / "attention.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_nan_loss_stops_training_with_a_clear_message():
    policy = ARCHITECTURES["feedforward"]()
    with torch.no_grad():
        policy.head[-1].weight.fill_(float("nan"))
    with pytest.raises(FloatingPointError, match="Training loss became nan .* last checkpoint is kept"):
        policy.training_step(_batch(policy, 8), 0)


class _Payload:
    """Unpickling this would run code: a weights-only load must refuse it."""

    def __reduce__(self):
        return (print, ("unpickled!",))


def test_checkpoint_with_pickled_objects_is_refused_without_running_them(tmp_path, capsys):
    path = tmp_path / "pickled.ckpt"
    torch.save({"policy_class": "dagger_lightning.models.FeedForwardPolicy", "payload": _Payload()}, path)
    with pytest.raises(ValueError, match="cannot be read as a PyTorch checkpoint"):
        load_policy(path)
    assert "unpickled!" not in capsys.readouterr().out
    from dagger_lightning.checkpoint_io import AtomicCheckpointIO

    with pytest.raises(Exception, match="Weights only load failed"):  # what `fit --ckpt_path` uses
        AtomicCheckpointIO().load_checkpoint(path)
    assert "unpickled!" not in capsys.readouterr().out


@pytest.mark.parametrize("name", ["feedforward", "recurrent_attention"])
def test_channels_last_gives_the_same_logits(name):
    frames = _frames(4)
    torch.manual_seed(0)
    plain = ARCHITECTURES[name]().eval()
    fast = ARCHITECTURES[name](channels_last=True).eval()
    fast.load_state_dict(plain.state_dict())
    convs = [m.weight for m in fast.modules() if isinstance(m, torch.nn.Conv2d) and m.weight.shape[-1] > 1]
    assert convs and all(w.is_contiguous(memory_format=torch.channels_last) for w in convs)
    for a, b in zip(plain(frames), fast(frames)):
        torch.testing.assert_close(a, b)


@pytest.mark.slow  # compiling takes ~30 s per model on 2 cores
def test_compiled_forward_matches_and_keeps_checkpoint_keys():
    frames = _frames(4)
    plain = ARCHITECTURES["attention"]().eval()
    compiled = ARCHITECTURES["attention"](compile=True).eval()
    compiled.load_state_dict(plain.state_dict())
    assert compiled.state_dict().keys() == plain.state_dict().keys()
    for a, b in zip(plain(frames), compiled(frames)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)


def test_pilotnet_is_a_regression_system_and_compiles_like_the_others(monkeypatch):
    compiled = []

    def fake_compile(fn):  # torch.compile itself takes a minute here; what matters is that forward asks for it
        compiled.append(fn)
        return fn

    monkeypatch.setattr(torch, "compile", fake_compile)
    policy = ARCHITECTURES["pilotnet"](compile=True)
    names = [n for n, _ in policy.named_buffers()] + [n for n, _ in policy.named_modules()]
    assert not any("class_counts" in n or n.startswith("metrics") for n in names)
    policy.eval()
    with torch.no_grad():
        out = policy(_frames(2))
    assert compiled == [policy._logits] and [o.shape for o in out] == [(2, 3)]


def test_an_injected_trunk_trains_under_the_heads_and_its_checkpoint_rebuilds_it(tmp_path):
    import lightning as L
    from torch import nn

    from dagger_lightning.models import FeedForwardPolicy, PolicyModule
    from dagger_lightning.models.components.trunks import ConvTrunk, RecurrentConvTrunk

    torch.manual_seed(0)
    policy = PolicyModule(trunk=RecurrentConvTrunk((8, 8, 16, 16), recurrent_steps=2), steering_buckets=9)
    assert "trunk" not in policy.hparams and isinstance(policy.trunk, RecurrentConvTrunk)
    batch = {"frames": _frames(4), "labels": torch.zeros(4, 2, dtype=torch.long)}
    policy.model_step(batch, "train").backward()
    assert all(p.grad is not None for p in policy.trunk.parameters())
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, max_epochs=0)
    trainer.strategy.connect(policy)
    trainer.save_checkpoint(tmp_path / "injected.ckpt")
    reloaded = load_policy(tmp_path / "injected.ckpt")
    assert isinstance(reloaded.trunk, RecurrentConvTrunk) and reloaded.trunk.init_args["recurrent_steps"] == 2
    with torch.no_grad():
        for x, y in zip(policy.eval()(_frames(2)), reloaded(_frames(2)), strict=True):
            torch.testing.assert_close(x, y, rtol=0, atol=0)
    # The named policies are these trunks under the same heads: FeedForwardPolicy is ConvTrunk's.
    torch.manual_seed(0)
    named = FeedForwardPolicy()
    torch.manual_seed(0)
    injected = PolicyModule(trunk=ConvTrunk())
    assert all(torch.equal(a, b) for a, b in zip(named.state_dict().values(), injected.state_dict().values()))
    with pytest.raises(ValueError, match="builds its own trunk"):
        FeedForwardPolicy(trunk=ConvTrunk())
    # A trunk from outside the project trains, but its checkpoint is not rebuilt: one sentence says so.
    bare = PolicyModule(trunk=nn.Sequential(nn.Conv2d(3, 4, 4, 2), nn.ReLU()))
    trainer.strategy.connect(bare)
    trainer.save_checkpoint(tmp_path / "bare.ckpt")
    with pytest.raises(ValueError, match="foreign trunk 'torch.nn.modules.container.Sequential'.*load its state_dict"):
        load_policy(tmp_path / "bare.ckpt")
    with pytest.raises(ValueError, match="PolicyModule needs a trunk: --model.trunk CLASS"):
        PolicyModule()


def test_a_checkpoint_naming_a_foreign_trunk_runs_nothing(tmp_path):
    from dagger_lightning.models import PolicyModule
    from dagger_lightning.models.components.trunks import ConvTrunk

    policy = PolicyModule(trunk=ConvTrunk())
    checkpoint = {"state_dict": policy.state_dict(), "hyper_parameters": dict(policy.hparams)}
    policy.on_save_checkpoint(checkpoint)
    marker = tmp_path / "ran"
    checkpoint["trunk"] = {"class_path": "os.system", "init_args": {"command": f"touch {marker}"}}
    torch.save(checkpoint, tmp_path / "crafted.ckpt")
    with pytest.raises(ValueError, match="names a foreign trunk 'os.system'"):
        load_policy(tmp_path / "crafted.ckpt")
    assert not marker.exists()


def test_checkpoints_from_before_the_trunk_module_still_load():
    # Attention policies kept their stages at the top (stem., stage2., ..., gates.) until 2026-12-16.
    torch.manual_seed(0)
    policy = AttentionPolicy().eval()
    old = {(k[len("trunk.") :] if k.startswith("trunk.") else k): v for k, v in policy.state_dict().items()}
    assert "stem.0.weight" in old and "trunk.stem.0.weight" not in old
    reloaded = AttentionPolicy().eval()
    reloaded.load_state_dict(old)
    with torch.no_grad():
        for x, y in zip(policy(_frames(2)), reloaded(_frames(2)), strict=True):
            torch.testing.assert_close(x, y, rtol=0, atol=0)


@pytest.mark.parametrize("layout", ["from uint8", "contiguous", "channels_last"])
@pytest.mark.parametrize("size", [48, 64])
def test_the_resize_is_area_interpolation_bit_for_bit(layout, size):
    from dagger_lightning.models.base import _area_resize

    if layout == "from uint8":  # how frames arrive: NHWC uint8 viewed as NCHW floats
        frames = _frames(16, seed=size).permute(0, 3, 1, 2).float().div_(255.0)
    else:
        frames = torch.randn(16, 3, 96, 96, generator=torch.Generator().manual_seed(size))
        if layout == "channels_last":
            frames = frames.contiguous(memory_format=torch.channels_last)
    expected = torch.nn.functional.interpolate(frames, size=(size, size), mode="area")
    resized = _area_resize(frames, size)
    assert torch.equal(resized, expected) and resized.stride() == expected.stride()


def test_accuracies_are_logged_once_an_epoch_over_all_its_batches():
    import lightning as L

    policy = ARCHITECTURES["feedforward"]()
    frames = _frames(40, seed=3)
    rng = np.random.default_rng(3)
    labels = torch.from_numpy(np.stack([rng.integers(0, k, 40) for k in policy.action_set.head_sizes], axis=1))
    samples = [{"frames": f, "labels": y, "actions": torch.zeros(3)} for f, y in zip(frames, labels)]
    loader = torch.utils.data.DataLoader(samples, batch_size=16)  # 16 + 16 + 8: the epoch weighs every frame
    trainer = L.Trainer(max_epochs=1, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, num_sanity_val_steps=0)  # fmt: skip
    trainer.fit(policy, train_dataloaders=loader, val_dataloaders=loader)
    policy.eval()
    with torch.no_grad():
        logits = policy(frames)
    for i, name in enumerate(policy.action_set.head_names):
        expected = (logits[i].argmax(dim=1) == labels[:, i]).float().mean().item()
        assert trainer.callback_metrics[f"val/acc_{name}"].item() == pytest.approx(expected)
        assert 0.0 <= trainer.callback_metrics[f"train/acc_{name}"].item() <= 1.0
        assert policy.metrics["val_acc"][i].update_count == 0  # reset for the next epoch


def test_a_policy_pickles_without_its_compiled_forward():
    # Env workers get the learner by pickle; torch.compile's wrapper of the forward cannot be pickled.
    import pickle

    from dagger_lightning.models import FeedForwardPolicy

    policy = FeedForwardPolicy()
    policy._compiled_forward = lambda frames: frames  # a stand-in that pickle refuses, as it refuses the wrapper
    copy = pickle.loads(pickle.dumps(policy))
    assert copy._compiled_forward is None and policy._compiled_forward is not None
    assert all(torch.equal(a, b) for a, b in zip(policy.state_dict().values(), copy.state_dict().values()))


def test_an_ensemble_acts_on_the_mean_of_its_members_log_probabilities():
    from dagger_lightning.models import FeedForwardPolicy
    from dagger_lightning.models.ensemble import EnsemblePolicy

    torch.manual_seed(0)
    a, b = FeedForwardPolicy().eval(), FeedForwardPolicy().eval()  # two draws of the weights
    obs = _frames(16, seed=3).numpy()
    mean = [(x + y) / 2 for x, y in zip(a.log_probabilities(obs), b.log_probabilities(obs))]
    both = EnsemblePolicy([a, b]).act(obs)  # their trunks as one grouped stack: features within ~5e-7
    np.testing.assert_allclose(both, a._actions(mean), atol=1e-5)
    assert not np.allclose(both, a.act(obs)) and not np.allclose(both, b.act(obs))
    np.testing.assert_allclose(EnsemblePolicy([a, a]).act(obs), a.act(obs), atol=1e-6)  # one member twice: itself
    with steering_read_as(a, "argmax"), steering_read_as(b, "argmax"):
        # The mean is read as the members read their heads: here the most likely buckets.
        assert set(np.round(EnsemblePolicy([a, b]).act(obs)[:, 0], 6)) <= set(np.round(a.steering_values.numpy(), 6))
    with steering_read_as(a, "argmax"), pytest.raises(ValueError, match="read their steering differently"):
        EnsemblePolicy([a, b])  # a reads argmax inside the block, b its own expected


def test_an_ensemble_of_feed_forward_members_runs_their_trunks_as_one_stack():
    import pickle

    from dagger_lightning.models import FeedForwardPolicy, RecurrentPolicy
    from dagger_lightning.models.ensemble import EnsemblePolicy

    torch.manual_seed(0)
    members = [FeedForwardPolicy(normalize="frame").eval() for _ in range(3)]
    obs = _frames(6, seed=5).numpy()
    ensemble = EnsemblePolicy(members)
    assert ensemble._groupable()
    grouped = ensemble._grouped(obs)
    for member, heads in zip(members, grouped, strict=True):
        for own, stacked in zip(member.log_probabilities(obs), heads, strict=True):
            assert stacked.shape == own.shape
            torch.testing.assert_close(stacked, own, atol=1e-5, rtol=0)
    copy = pickle.loads(pickle.dumps(ensemble))  # as an env worker gets it: the stack is rebuilt there
    assert copy._stack is None
    np.testing.assert_allclose(copy.act(obs), ensemble.act(obs), atol=1e-6)
    # Members that read a frame differently, or have another trunk, each run their own forward pass.
    assert not EnsemblePolicy([members[0], FeedForwardPolicy(normalize="fixed").eval()])._groupable()
    mixed = EnsemblePolicy([members[0], RecurrentPolicy().eval()])
    assert not mixed._groupable()
    mean = [(x + y) / 2 for x, y in zip(*(m.log_probabilities(obs) for m in mixed.members))]
    np.testing.assert_array_equal(mixed.act(obs), members[0]._actions(mean))


def test_an_ensemble_of_pilotnets_averages_their_actions():
    from dagger_lightning.models import PilotNetPolicy
    from dagger_lightning.models.ensemble import EnsemblePolicy

    torch.manual_seed(0)
    a, b = PilotNetPolicy().eval(), PilotNetPolicy().eval()
    obs = _frames(8, seed=4).numpy()
    np.testing.assert_allclose(EnsemblePolicy([a, b]).act(obs), (a.act(obs) + b.act(obs)) / 2, atol=1e-6)
    with pytest.raises(TypeError, match="regresses its action"):
        a.log_probabilities(obs)


@pytest.mark.parametrize(
    "members, message",
    [
        (lambda: [ARCHITECTURES["feedforward"]()], "at least 2 policies, got 1"),
        (lambda: [ARCHITECTURES["feedforward"](), ARCHITECTURES["feedforward"](steering_buckets=7)], "one action set"),
        (lambda: [ARCHITECTURES["feedforward"](), ARCHITECTURES["pilotnet"]()], "cannot mix classification"),
        (
            lambda: [ARCHITECTURES["feedforward"](steering_decode="argmax"), ARCHITECTURES["feedforward"]()],
            "read their steering differently",
        ),
    ],
)
def test_an_ensemble_refuses_members_that_cannot_drive_as_one(members, message):
    from dagger_lightning.models.ensemble import EnsemblePolicy

    with pytest.raises(ValueError, match=message):
        EnsemblePolicy(members())


@pytest.mark.parametrize("name", ["feedforward", "recurrent_attention"])
def test_ensemble_trunks_are_whole_networks_each_drawn_and_trained_on_their_own(name, tmp_path):
    import lightning as L

    torch.manual_seed(0)
    policy = ARCHITECTURES[name](ensemble=3, ensemble_trunks=True)
    trunks = [policy.trunk, *policy.ensemble_trunks]
    assert len(trunks) == 3 and len(policy.ensemble_heads) == 2
    first = [dict(t.named_parameters()) for t in trunks]
    conv = next(k for k, v in first[0].items() if v.dim() == 4)  # the first convolution's weight
    assert not torch.equal(first[0][conv], first[1][conv]) and not torch.equal(first[1][conv], first[2][conv])
    before = {k: v.detach().clone() for k, v in policy.named_parameters()}
    optimiser = policy.configure_optimizers()
    policy.train()
    policy.model_step(_batch(policy, 16), "train").backward()
    optimiser.step()
    assert [k for k, v in policy.named_parameters() if torch.equal(v, before[k])] == []
    # The policy acts on the mean of its members' log-probabilities, each member its own trunk and head.
    policy.eval()
    frames = _frames(4)
    with torch.no_grad():
        x = policy.preprocess(frames)
        members = [torch.split(h(torch.flatten(t(x), 1)), list(policy.action_set.head_sizes), dim=1)
                   for t, h in zip(trunks, [policy.head, *policy.ensemble_heads])]  # fmt: skip
        mean = [torch.stack([m[i].log_softmax(1) for m in members]).mean(0) for i in range(len(members[0]))]
        for a, b in zip(policy(frames), mean, strict=True):
            torch.testing.assert_close(a, b)
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, max_epochs=0)
    trainer.strategy.connect(policy)
    trainer.save_checkpoint(tmp_path / "policy.ckpt")
    with torch.no_grad():
        for a, b in zip(policy(frames), load_policy(tmp_path / "policy.ckpt")(frames), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_ensemble_trunks_need_an_ensemble():
    with pytest.raises(ValueError, match="ensemble_trunks needs an ensemble of at least 2 members .*got 1"):
        ARCHITECTURES["feedforward"](ensemble_trunks=True)


def test_ensemble_conv_trunks_forward_as_one_grouped_stack_in_eval_mode_and_follow_their_weights():
    torch.manual_seed(0)
    policy = ARCHITECTURES["feedforward"](ensemble=3, ensemble_trunks=True, channels=[8, 16, 32, 64])
    trunks = [policy.trunk, *policy.ensemble_trunks]
    optimiser = policy.configure_optimizers()
    frames = _frames(4)

    def in_turn():
        return [torch.flatten(t(policy.preprocess(frames)), 1) for t in trunks]

    def grouped():
        return policy._member_features(policy.preprocess(frames))

    for step in range(2):  # the stack is rebuilt after each optimiser step and batch-norm update
        policy.train()
        with torch.no_grad():  # training mode normalises by the batch: the trunks themselves, to the bit
            for a, b in zip(grouped(), in_turn(), strict=True):
                torch.testing.assert_close(a, b, rtol=0, atol=0)
        policy.model_step(_batch(policy, 16, seed=step), "train").backward()
        optimiser.step()
        optimiser.zero_grad()
        policy.eval()
        with torch.no_grad():
            for a, b in zip(grouped(), in_turn(), strict=True):
                torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
            stack = policy.__dict__["_grouped"][2]
            assert policy._grouped_stack(trunks) is stack  # unchanged weights: the same stack
            assert sum(isinstance(m, torch.nn.Conv2d) for m in stack) == 4 and stack[2].groups == 3
    with torch.no_grad():
        trunks[1][0][0].weight.mul_(2.0)  # an in-place change in eval mode, as load_state_dict makes
        for a, b in zip(grouped(), in_turn(), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    features = policy._member_features(policy.preprocess(frames))  # autograd on: the trunks, so gradients reach them
    features[0].sum().backward()
    assert trunks[0][0][0].weight.grad is not None
    recurrent = ARCHITECTURES["recurrent"](ensemble=2, ensemble_trunks=True).eval()
    assert recurrent._grouped_stack([recurrent.trunk, *recurrent.ensemble_trunks]) is None  # ConvTrunks only

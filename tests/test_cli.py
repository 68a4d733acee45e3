"""Bad input to `fit` ends with one clear sentence and a non-zero exit, and writes nothing."""

import subprocess
import sys

import pytest


def fit(tmp_path, *flags):
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", "--config", "configs/quickstart.yaml",
           "--trainer.default_root_dir", str(tmp_path / "run"), *flags]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--dagger.rounds", "0"], "dagger.rounds must be at least 1, got 0"),
        (["--dagger.beta", "constant", "--dagger.beta_value", "1.5"], "dagger.beta_value must be in [0, 1], got 1.5"),
        (["--dagger.episodes_per_round", "-3"], "dagger.episodes_per_round must be at least 1, got -3"),
        (["--dagger.palette", "pink"], "valid palettes are: normal, green, purple, blue, random"),
        (["--model.dropout", "1.5"], "dropout must be in [0, 1), got 1.5"),
        (["--dagger.no_such_key", "1"], "no_such_key"),
        (["--model", "TransformerPolicy"], "valid architectures are: feedforward (FeedForwardPolicy), recurrent"),
        (["--trainer.default_root_dir", "/proc/dagger_run"], "'/proc/dagger_run' cannot be written"),
    ],
)
def test_bad_fit_input(tmp_path, flags, message):
    done = fit(tmp_path, *flags)
    assert done.returncode != 0
    assert message in done.stderr, done.stderr[-1500:]
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "run" / "data").exists()


def test_help_lists_the_dagger_section():
    done = subprocess.run([sys.executable, "-m", "dagger_lightning", "fit", "--help"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0
    assert "--dagger.rounds" in done.stdout and "--dagger.beta" in done.stdout


def test_short_architecture_names_are_accepted(tmp_path):
    done = fit(tmp_path, "--model", "recurrent_attention", "--print_config")
    assert done.returncode == 0, done.stderr[-1500:]
    assert "RecurrentAttentionPolicy" in done.stdout


def _checkpoint(path, architecture="feedforward", **hparams):
    import lightning as L

    from dagger_lightning.models import ARCHITECTURES

    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, max_epochs=0)
    trainer.strategy.connect(ARCHITECTURES[architecture](**hparams))
    trainer.save_checkpoint(path)
    return path


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: _checkpoint(p, action_mode="steering-only"), "trained with --model.action_mode steering-only"),
        (lambda p: _checkpoint(p, "attention"), "holds AttentionPolicy weights, but this run configures FeedForward"),
        (lambda p: p.write_bytes(b"not a checkpoint") and p, "cannot be read as a PyTorch checkpoint"),
        (lambda p: p, "does not exist"),
    ],
)
def test_a_checkpoint_that_does_not_fit_the_run_is_refused_before_any_rollout(tmp_path, make, message):
    ckpt = tmp_path / "other.ckpt"
    make(ckpt)
    done = fit(tmp_path, "--ckpt_path", str(ckpt))
    assert done.returncode == 2
    assert message in done.stderr and done.stderr.strip().splitlines()[-1].startswith("error:"), done.stderr[-1500:]
    assert not (tmp_path / "run" / "data").exists()

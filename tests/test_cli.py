"""Bad input to `fit` ends with one clear sentence and a non-zero exit, and writes nothing."""

import importlib
import subprocess
import sys

import pytest
import yaml

from dagger_lightning.models.base import reads_steering_classes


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
        (["--dagger.palette", "pink"], "valid palettes are: normal, green, purple, blue, random, color, color3"),
        (["--model.augment", "[netrand, cutout]"], "'cutout'; valid augmentations: jitter, grayscale, netrand, shift"),
        (["--model.dropout", "1.5"], "dropout must be in [0, 1), got 1.5"),
        (["--dagger.no_such_key", "1"], "no_such_key"),
        (["--model", "TransformerPolicy"], "valid architectures are: feedforward (FeedForwardPolicy), recurrent"),
        (["--trainer.default_root_dir", "/proc/dagger_run"], "'/proc/dagger_run' cannot be written"),
        (
            ["--dagger.method", "q-dagger"],
            "Unknown dagger.method 'q-dagger'; valid: dagger, hg-dagger, ensemble-dagger",
        ),
        (["--dagger.method", "ensemble-dagger"], "needs a policy with several heads; set --model.ensemble 5"),
        (
            ["--dagger.method", "forward-training", "--dagger.rounds", "1", "--dagger.validate_from", "0"],
            "forward-training needs at least 2 rounds",
        ),
        (["--dagger.rounds", "2"], "--dagger.validate_from must be below --dagger.rounds (2), got 3"),
        (
            ["--dagger.method", "forward-training", "--dagger.keep_rounds", "true", "--dagger.collect_decode", "null"],
            "forward training drives a network per segment (best.ckpt holds them all); set them to false and 0",
        ),
        (["--dagger.snapshot_rounds", "1"], "--dagger.snapshot_rounds must be 0 (off) or at least 2, got 1"),
        (["--dagger.keep_rounds", "false"], "set --dagger.keep_rounds true as well"),  # the quickstart's snapshot
        (["--dagger.snapshot_rule", "best"], "Unknown --dagger.snapshot_rule 'best'; valid: margin, always"),
        (["--dagger.average_rounds", "3"], "both make the run's policy of its last rounds"),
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
    for flag in (
        "--dagger.method",
        "--dagger.hg_distance",
        "--dagger.ensemble_rate",
        "--dagger.smile_alpha",
        "--dagger.snapshot_rounds",
        "forward-training",
    ):
        assert flag in done.stdout
    assert done.stdout.startswith("usage: python -m dagger_lightning")


def test_policy_module_takes_a_trunk_from_the_command_line(tmp_path):
    done = fit(tmp_path, "--model", "PolicyModule", "--model.trunk", "ConvTrunk", "--model.trunk.channels",
               "[8, 16, 32, 64]", "--print_config")  # fmt: skip
    assert done.returncode == 0, done.stderr[-1500:]
    assert "class_path: dagger_lightning.models.components.trunks.ConvTrunk" in done.stdout
    assert "- 8\n" in done.stdout


def test_model_help_names_the_augmentations_and_normalisations():
    done = subprocess.run([sys.executable, "-m", "dagger_lightning", "fit", "--model", "feedforward", "--model.help",
                           "FeedForwardPolicy"], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr[-1000:]
    for name in ("--model.augment", "netrand", "grayscale", "shift", "--model.normalize", "frame"):
        assert name in done.stdout, name


def test_top_level_help_lists_every_command(capsys):
    from dagger_lightning.cli import main, program_name

    assert program_name("/x/dagger_lightning/__main__.py") == "python -m dagger_lightning"
    assert program_name("/venv/bin/dagger-lightning") == "dagger-lightning"
    for argv in ([], ["--help"]):
        main(argv)
        out = capsys.readouterr().out
        assert out.startswith("usage: ") and "COMMAND [--help]" in out.splitlines()[0]
        commands = [line.split()[0] for line in out.split("commands:")[1].splitlines() if line.startswith("  ")]
        assert commands == ["fit", "validate", "test", "predict", "evaluate", "report", "sweep", "ensemble", "export",
                            "drive"]  # fmt: skip


# The class-path-only configs compose alike; recurrent stands for them, PilotNet overrides more.
@pytest.mark.parametrize("name", ["recurrent", "pilotnet"])
def test_each_architecture_config_composes_with_the_quickstart(name):
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", "--config", "configs/quickstart.yaml",
           "--config", f"configs/models/{name}.yaml", "--print_config"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-1500:]
    config = yaml.safe_load(done.stdout)
    module, _, cls = config["model"]["class_path"].rpartition(".")
    policy = getattr(importlib.import_module(module), cls)(**config["model"]["init_args"])  # builds at its input size
    decode = config["dagger"]["collect_decode"]  # the callback refuses argmax collection for a regressor
    assert decode is None or reads_steering_classes(policy), f"{name}: collect_decode {decode} needs steering classes"


def test_the_robust_config_builds_three_whole_networks_under_one_policy():
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", "--config", "configs/robust.yaml", "--print_config"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-1500:]
    config = yaml.safe_load(done.stdout)
    module, _, cls = config["model"]["class_path"].rpartition(".")
    policy = getattr(importlib.import_module(module), cls)(**config["model"]["init_args"])
    assert policy.ensemble_size == 3 and len(policy.ensemble_trunks) == 2
    assert config["dagger"]["palette"] == ["normal", "random"]


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--config", "configs/none.yaml"], "--config 'configs/none.yaml' does not exist"),
        (["--seeds", "1", "1"], "--seeds needs at least 2 distinct seeds >= 0, got 1 1"),
        (["--seeds", "4"], "--seeds needs at least 2 distinct seeds >= 0, got 4"),
        (["--seed", "4"], "--seed is ambiguous here: give the training seeds as --seeds"),
        (["--dagger.seed", "4"], "--dagger.seed, --trainer.default_root_dir and --ckpt_path are set per seed"),
        (["--ckpt_path", "last"], "--dagger.seed, --trainer.default_root_dir and --ckpt_path are set per seed"),
        (["--palette", "pink"], "Unknown --palette 'pink'; valid: normal, green"),
        (["--max_episode_steps", "0"], "--episodes and --max_episode_steps must be at least 1, got 20 and 0"),
        (["--test_seed", "600000"], "Evaluation seeds 600000..600019 leave the test range"),
    ],
)
def test_bad_ensemble_input_is_one_sentence_before_any_fit(tmp_path, capsys, flags, message):
    from dagger_lightning.ensemble import main

    config = [] if "--config" in flags else ["--config", "configs/quickstart.yaml"]
    assert main([*config, "--output", str(tmp_path / "ensemble"), *flags]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "ensemble").exists()  # nothing fitted, no folder made


def test_ensemble_names_each_seeds_wandb_run_after_the_configs_run_name(tmp_path):
    from dagger_lightning.ensemble import wandb_name_flags

    named = ["--trainer.logger.init_args.name", "quickstart-seed2"]
    assert wandb_name_flags(["configs/quickstart.yaml"], [], 2) == named
    later = tmp_path / "later.yaml"  # a later config's logger is the one the fit uses
    later.write_text("trainer:\n  logger: false\n")
    assert wandb_name_flags(["configs/quickstart.yaml", str(later)], [], 2) == []
    assert wandb_name_flags(["configs/quickstart.yaml"], ["--trainer.logger", "false"], 2) == []
    assert wandb_name_flags(["configs/quickstart.yaml"], ["--trainer.logger.init_args.name=mine"], 2) == []
    later.write_text("model:\n  init_args:\n    lr: 0.01\n")  # no word on the logger: the first config's stands
    assert wandb_name_flags(["configs/robust.yaml", str(later)], [], 0)[1] == "robust-seed0"

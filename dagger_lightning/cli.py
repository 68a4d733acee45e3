"""The command line: ``python -m dagger_lightning {fit,validate,evaluate,report,sweep,export,drive} ...``.

``fit`` and friends are LightningCLI: every constructor argument of the model,
the datamodule, the trainer and the DAgger callback (``--dagger.*``) is a flag
and a config key. ``evaluate`` measures the expert or a checkpoint, ``report``
writes the paper's tables and graphs from runs, ``sweep`` runs the paper's
experiments and the report, ``export`` writes a run's aggregate as a Minari dataset,
``drive`` lets a human take over from the learner at the keyboard.

    python -m dagger_lightning fit --config configs/quickstart.yaml --dagger.rounds 5
    python -m dagger_lightning evaluate --ckpt_path runs/quickstart/checkpoints/best.ckpt
"""

from __future__ import annotations

import os
import signal
import sys
import tempfile
from pathlib import Path

from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningCLI
from lightning.pytorch.plugins.io import TorchCheckpointIO
from lightning.pytorch.utilities.exceptions import SIGTERMException

from dagger_lightning.checkpoint_io import AtomicCheckpointIO
from dagger_lightning.dagger.callback import DAggerCallback
from dagger_lightning.data import AggregatedDataModule
from dagger_lightning.models import ARCHITECTURES, PolicyModule, check_checkpoint_matches, constructor_arguments
from dagger_lightning.runfolder import CHECKPOINT_DIRNAME, LAST_CHECKPOINT, RunLock

LIGHTNING_COMMANDS = {
    "fit": "train a policy with DAgger (or BC): every round's rollouts, training and validation",
    "validate": "the validation loss and accuracy of a checkpoint on a run's aggregate",
    "test": "Lightning's test loop over a datamodule (the driving test is `evaluate`)",
    "predict": "Lightning's predict loop over a datamodule",
}
EXTRA_COMMANDS = {
    "evaluate": "measure the expert or a checkpoint on test seeds, on one palette or all",
    "report": "the paper's tables and graphs from finished runs",
    "sweep": "the paper's experiments (4 architectures x regularisation, DAgger vs BC), then the report",
    "ensemble": "fit one recipe over several training seeds, then evaluate their best.ckpt as one policy",
    "export": "write a run's aggregate as a Minari dataset (fit --data.minari_dataset trains from one)",
    "drive": "the learner drives, you take over with the arrow keys; your takeovers become training data",
}


def program_name(argv0: str | None = None) -> str:
    """The name the user typed: ``python -m dagger_lightning`` or the console script's."""
    argv0 = sys.argv[0] if argv0 is None else argv0
    name = Path(argv0).name
    return "python -m dagger_lightning" if name in ("__main__.py", "-m", "") else name


def top_level_help(prog: str) -> str:
    """Every subcommand with one line each (LightningCLI's own help lists only its four)."""
    width = max(map(len, {**LIGHTNING_COMMANDS, **EXTRA_COMMANDS}))
    lines = [
        f"usage: {prog} COMMAND [--help] [options]",
        "",
        "Imitation learning with DAgger on CarRacing, in PyTorch Lightning.",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {text}" for name, text in {**LIGHTNING_COMMANDS, **EXTRA_COMMANDS}.items()]
    lines += ["", f"`{prog} COMMAND --help` lists a command's options, e.g. `{prog} fit --help`."]
    return "\n".join(lines)


class DaggerCLI(LightningCLI):
    """LightningCLI with the ``dagger:`` section and run-folder defaults."""

    def add_arguments_to_parser(self, parser) -> None:
        parser.add_lightning_class_args(DAggerCallback, "dagger")

    def _set_seed(self) -> None:
        """One run seed: unless ``--seed_everything`` is given, it is ``--dagger.seed``.

        LightningCLI's default (True) draws a random seed, and a config's fixed one
        made every ``--dagger.seed`` start from the same weights and batch order.
        LightningCLI has no public hook between parsing and seeding, hence the override.
        """
        config = self.config.get(self.subcommand, self.config) if self.subcommand else self.config
        if config.get("seed_everything") is True and config.get("dagger") is not None:
            config.seed_everything = int(config.dagger.seed)
        super()._set_seed()

    def before_instantiate_classes(self) -> None:
        config = self.config.get(self.subcommand, self.config)
        root = config.trainer.default_root_dir or os.getcwd()
        logger = config.trainer.get("logger")
        if isinstance(logger, dict) or hasattr(logger, "class_path"):
            if "Wandb" in str(logger.class_path) and logger.init_args.get("save_dir") in (None, "", "."):
                logger.init_args.save_dir = str(root)  # keep W&B's files inside the run folder
        try:
            Path(root).mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=root):
                pass
        except OSError as error:
            raise ValueError(
                f"--trainer.default_root_dir {str(root)!r} cannot be written ({error.strerror}); pass a writable one."
            ) from error
        if self.subcommand == "fit" and not _is_secondary_rank():
            # One writer per run folder, for the life of this process (DDP's other ranks share rank 0's).
            self._run_lock = RunLock(root).acquire()

    def _parse_ckpt_path(self) -> None:
        """Check ``--ckpt_path`` before anything runs, then take the model's settings from it.

        LightningCLI's own version replaces the configured model with the
        checkpoint's hyperparameters without a word, and fails with a parser dump
        on a foreign file; here a checkpoint of another architecture or action set
        than the configuration asks for is refused in one sentence.
        """
        subcommand = self.config.get("subcommand")
        if not subcommand:
            return
        config = self.config[subcommand]
        ckpt_path = config.get("ckpt_path")
        if ckpt_path == "last":
            root = config.trainer.default_root_dir or os.getcwd()
            ckpt_path = Path(root) / CHECKPOINT_DIRNAME / LAST_CHECKPOINT
            if not ckpt_path.is_file():
                return  # Lightning warns and starts afresh
        elif not ckpt_path or ckpt_path in ("best", "hpc", "registry"):
            return
        model = config.model
        init_args = dict(vars(model.init_args)) if model.get("init_args") else {}
        checkpoint = check_checkpoint_matches(ckpt_path, model.class_path, init_args)
        if subcommand == "fit" and "optimizer_states" not in checkpoint:
            raise ValueError(
                f"--ckpt_path {str(ckpt_path)!r} holds weights only (a --dagger.keep_rounds round), not a point to "
                "resume from; resume from last.ckpt, or drive it with `evaluate --ckpt_path`."
            )
        hparams = constructor_arguments(checkpoint["hyper_parameters"])
        if "trunk" in checkpoint:  # an injected trunk is no hyperparameter; the checkpoint names it
            hparams["trunk"] = checkpoint["trunk"]
        self.config = self.parser.parse_object(
            {subcommand: {"model": {"class_path": checkpoint["policy_class"], "init_args": hparams}}}, self.config
        )

    def before_fit(self) -> None:
        strategy = self.trainer.strategy
        if type(strategy.checkpoint_io) is TorchCheckpointIO:  # a user's own plugin is left alone
            strategy.checkpoint_io = AtomicCheckpointIO()
        root = Path(self.trainer.default_root_dir)
        for callback in self.trainer.callbacks:
            if isinstance(callback, ModelCheckpoint) and callback.dirpath is None:
                callback.dirpath = str(root / CHECKPOINT_DIRNAME)
            if isinstance(callback, DAggerCallback):  # before the run folder gets any data
                callback.method.check(self.model)


def _is_secondary_rank() -> bool:
    """True in a DDP process other than the one the user started (Lightning sets these variables)."""
    return any(int(os.environ.get(name, "0") or 0) > 0 for name in ("RANK", "LOCAL_RANK", "NODE_RANK"))


def _resolve_model_name(argv: list[str]) -> list[str]:
    """Accept ``--model attention`` as ``--model AttentionPolicy``; refuse an unknown bare name in one sentence."""
    names = {cls.__name__: cls.__name__ for cls in ARCHITECTURES.values()}
    names.update({short: cls.__name__ for short, cls in ARCHITECTURES.items()})
    names["PolicyModule"] = "PolicyModule"  # with --model.trunk: the heads on any trunk
    argv = list(argv)
    for i, arg in enumerate(argv):
        if arg == "--model" and i + 1 < len(argv):
            index, value = i + 1, argv[i + 1]
        elif arg.startswith("--model="):
            index, value = i, arg.partition("=")[2]
        else:
            continue
        if not value.isidentifier():  # a dotted class path, a config file or a dict: jsonargparse's job
            continue
        if value not in names:
            valid = ", ".join(f"{short} ({cls.__name__})" for short, cls in ARCHITECTURES.items())
            raise ValueError(
                f"Unknown architecture --model {value!r}; valid architectures are: {valid}; "
                "or PolicyModule with --model.trunk CLASS (components/trunks.py)."
            )
        argv[index] = names[value] if index == i + 1 else f"--model={names[value]}"
    return argv


def main(argv: list[str] | None = None) -> None:
    from_command_line = argv is None
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] != "drive":  # drive opens a real window; everything else renders off-screen
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    if hasattr(signal, "SIGXFSZ"):  # past a file-size limit a write fails (one sentence) instead of killing us
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    if argv and argv[0] in EXTRA_COMMANDS:
        sys.exit(_extra_command(argv[0])(argv[1:]))
    if not argv or argv[0] in ("-h", "--help"):
        print(top_level_help(program_name()))
        return
    try:
        argv = _resolve_model_name(argv)
        if from_command_line:  # LightningCLI reads sys.argv itself and warns when also given args
            sys.argv[1:] = argv
        _run_lightning_cli(None if from_command_line else argv)
    except SIGTERMException:  # Lightning stops at the next batch and exits 0 unless told otherwise
        print(
            "error: stopped by SIGTERM; what was saved is kept: resume with --ckpt_path last.",
            file=sys.stderr,
        )
        sys.exit(128 + signal.SIGTERM)
    except (ValueError, TypeError, FileNotFoundError, NotADirectoryError, RuntimeError, FloatingPointError) as error:
        # Errors a user causes (a bad value, a missing file, damaged data) end in one
        # sentence; DAGGER_DEBUG=1 shows the traceback.
        if os.environ.get("DAGGER_DEBUG"):
            raise
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)


def _extra_command(name: str):
    """The ``main`` of a non-Lightning subcommand, imported only when used."""
    if name == "evaluate":
        from dagger_lightning.evaluation.evaluate import main
    elif name == "report":
        from dagger_lightning.report import main
    elif name == "export":
        from dagger_lightning.export import main
    elif name == "drive":
        from dagger_lightning.drive import main
    elif name == "ensemble":
        from dagger_lightning.ensemble import main
    else:
        from dagger_lightning.sweep import main
    return main


def _run_lightning_cli(argv: list[str] | None) -> None:
    DaggerCLI(
        PolicyModule,
        AggregatedDataModule,
        subclass_mode_model=True,
        args=argv,
        parser_kwargs={"prog": program_name()},
        save_config_kwargs={"overwrite": True},
        trainer_defaults={
            # last.ckpt after every epoch; DAggerCallback writes best.ckpt by validation return.
            "callbacks": [ModelCheckpoint(save_last=True, save_top_k=0)]
        },
    )

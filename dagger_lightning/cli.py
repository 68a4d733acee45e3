"""The command line: ``python -m dagger_lightning {fit,validate,evaluate} ...``.

``fit`` and friends are LightningCLI: every constructor argument of the model,
the datamodule, the trainer and the DAgger callback (``--dagger.*``) is a flag
and a config key. ``evaluate`` measures the expert or a checkpoint.

    python -m dagger_lightning fit --config configs/quickstart.yaml --dagger.rounds 5
    python -m dagger_lightning evaluate --ckpt_path runs/quickstart/checkpoints/best.ckpt
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.cli import LightningCLI

from dagger_lightning.dagger.callback import CHECKPOINT_DIRNAME, DAggerCallback
from dagger_lightning.data import AggregatedDataModule
from dagger_lightning.models import PolicyModule

EXTRA_COMMANDS = {"evaluate": "measure the expert or a checkpoint on test seeds"}


class DaggerCLI(LightningCLI):
    """LightningCLI with the ``dagger:`` section and run-folder defaults."""

    def add_arguments_to_parser(self, parser) -> None:
        parser.add_lightning_class_args(DAggerCallback, "dagger")

    def before_instantiate_classes(self) -> None:
        config = self.config.get(self.subcommand, self.config)
        root = config.trainer.default_root_dir or os.getcwd()
        logger = config.trainer.get("logger")
        if isinstance(logger, dict) or hasattr(logger, "class_path"):
            if "Wandb" in str(logger.class_path) and logger.init_args.get("save_dir") in (None, "", "."):
                logger.init_args.save_dir = str(root)  # keep W&B's files inside the run folder
        Path(root).mkdir(parents=True, exist_ok=True)

    def before_fit(self) -> None:
        root = Path(self.trainer.default_root_dir)
        for callback in self.trainer.callbacks:
            if isinstance(callback, ModelCheckpoint) and callback.dirpath is None:
                callback.dirpath = str(root / CHECKPOINT_DIRNAME)


def main(argv: list[str] | None = None) -> None:
    from_command_line = argv is None
    argv = sys.argv[1:] if argv is None else argv
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    if argv and argv[0] == "evaluate":
        from dagger_lightning.evaluation.evaluate import main as evaluate_main

        sys.exit(evaluate_main(argv[1:]))
    if not argv or argv[0] in ("-h", "--help"):
        print("Extra subcommands: " + "; ".join(f"{k}: {v}" for k, v in EXTRA_COMMANDS.items()))
    try:
        _run_lightning_cli(argv, from_command_line)
    except (ValueError, TypeError, FileNotFoundError, NotADirectoryError, RuntimeError, FloatingPointError) as error:
        # Errors a user causes (a bad value, a missing file, damaged data) end in one
        # sentence; DAGGER_DEBUG=1 shows the traceback.
        if os.environ.get("DAGGER_DEBUG"):
            raise
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)


def _run_lightning_cli(argv: list[str], from_command_line: bool) -> None:
    DaggerCLI(
        PolicyModule,
        AggregatedDataModule,
        subclass_mode_model=True,
        args=None if from_command_line else argv,
        save_config_kwargs={"overwrite": True},
        trainer_defaults={
            # last.ckpt after every epoch; DAggerCallback writes best.ckpt by validation return.
            "callbacks": [ModelCheckpoint(save_last=True, save_top_k=0)]
        },
    )

"""The command line's entry point: ``python -m dagger_lightning`` and the ``dagger-lightning`` script.

A command that drives episodes in env workers (``fit``, ``evaluate``) starts their forkserver
(``dagger.server``) before it imports the command itself, so that the server's imports and
the main process's (torch, Lightning, seconds each) run side by side on the cores instead of
one after the other. Every other command, and a fit or evaluate that only prints its help or
config, goes straight to ``cli.main``.
"""

from __future__ import annotations

import sys

WORKER_COMMANDS = ("fit", "evaluate")
_NO_RUN = ("-h", "--help", "--print_config")


def drives_workers(argv: list[str]) -> bool:
    """Whether the command in ``argv`` (without the program's name) will drive env workers."""
    return bool(argv) and argv[0] in WORKER_COMMANDS and not any(a.split("=")[0] in _NO_RUN for a in argv[1:])


def main() -> None:
    if drives_workers(sys.argv[1:]):
        from dagger_lightning.dagger.server import start_server

        start_server()
    from dagger_lightning.cli import main as cli_main

    cli_main()

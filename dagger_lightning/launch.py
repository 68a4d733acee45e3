"""The command line's entry point: ``python -m dagger_lightning`` and the ``dagger-lightning`` script.

A command that drives episodes in env workers (``fit``, ``evaluate``) starts their forkserver
(``dagger.server``) before it imports the command itself, so that the server's imports and
the main process's (torch, Lightning, seconds each) run side by side on the cores instead of
one after the other. Every other command, a fit or evaluate that only prints its help or
config, and one that asks for a single env (which runs in the main process, no worker), goes
straight to ``cli.main``.
"""

from __future__ import annotations

import sys

WORKER_COMMANDS = ("fit", "evaluate")
_NO_RUN = ("-h", "--help", "--print_config")
# Where each command takes its env slots from: fit's flag (or its config files' dagger.num_envs), evaluate's flag.
_NUM_ENVS_FLAG = {"fit": "--dagger.num_envs", "evaluate": "--num_envs"}


def _flags(args: list[str]):
    """(name, value) of each argument: ``--name=value``, or ``--name`` and the argument after it
    (None at the end); a value read as a name too is harmless to the checks below."""
    for i, arg in enumerate(args):
        name, eq, inline = arg.partition("=")
        yield name, inline if eq else (args[i + 1] if i + 1 < len(args) else None)


def _config_num_envs(path: str):
    """The ``dagger.num_envs`` a fit config file sets, or None where it sets none or cannot be read
    (the command reads it again, and says what is wrong with it)."""
    import yaml

    try:
        with open(path) as f:
            config = yaml.safe_load(f)
    except (OSError, yaml.YAMLError):
        return None
    dagger = config.get("dagger") if isinstance(config, dict) else None
    return dagger.get("num_envs") if isinstance(dagger, dict) else None


def _asks_for_one_env(command: str, args: list[str]) -> bool:
    """Whether ``args`` set the command's env slots to 1 (one env runs in the main process:
    ``rollout.make_vector_env``), the last setting winning as on the command line (``--config``/``-c``
    files for fit, and the flag itself, in their order)."""
    value = None
    for name, given in _flags(args):
        if name == _NUM_ENVS_FLAG[command]:
            value = given
        elif command == "fit" and name in ("-c", "--config") and given is not None:
            from_file = _config_num_envs(given)
            value = value if from_file is None else from_file
    return str(value).strip() == "1"


def drives_workers(argv: list[str]) -> bool:
    """Whether the command in ``argv`` (without the program's name) will drive env workers. A guess
    from the arguments alone, which only decides when the server starts: where it is wrong, the
    server starts when the first worker is asked for (its imports then after the command's), or
    starts and idles."""
    if not argv or argv[0] not in WORKER_COMMANDS or any(name in _NO_RUN for name, _ in _flags(argv[1:])):
        return False
    return not _asks_for_one_env(argv[0], argv[1:])


def main() -> None:
    if drives_workers(sys.argv[1:]):
        from dagger_lightning.dagger.server import start_server

        start_server()
    from dagger_lightning.cli import main as cli_main

    cli_main()

"""A run folder: the names of its files, how they are written, and who may write them.

Layout of ``--trainer.default_root_dir``::

    checkpoints/best.ckpt   the best validation return     checkpoints/last.ckpt  the resume point
    checkpoints/policy.json the run's policy: the checkpoints that drive as one (best.ckpt, or a
                            snapshot of the last rounds' round{i}.ckpt: ``--dagger.snapshot_rounds``)
    data/                   the aggregate (data/store.py)   history.json           per-round metrics
    evaluation.json         ``evaluate --palette all``      media/  wandb/         videos, W&B run
    .lock                   held by the one process writing the folder

Every file is written whole or not at all (``atomic_write_bytes``), and one
process at a time writes a folder (``RunLock``). Everything above this module
imports these names from here.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import tempfile
from pathlib import Path

from dagger_lightning.faults import crash_point

CHECKPOINT_DIRNAME = "checkpoints"
BEST_CHECKPOINT = "best.ckpt"
LAST_CHECKPOINT = "last.ckpt"
ROUND_CHECKPOINT = "round{}.ckpt"  # --dagger.keep_rounds: one per validated round, weights only
POLICY_FILE = "policy.json"  # written after the last round: {"checkpoints": [names in its folder], ...}
DATA_DIRNAME = "data"
HISTORY_FILE = "history.json"
HISTORY_VERSION = 1
EVALUATION_FILE = "evaluation.json"
MEDIA_DIRNAME = "media"
LOCK_FILE = ".lock"


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# mkstemp makes its files 0600; a run's files get the mode open() would give them (0666 less the umask).
_UMASK = os.umask(0)
os.umask(_UMASK)
_FILE_MODE = 0o666 & ~_UMASK
# What a write fails with when the disk (or the quota, or RLIMIT_FSIZE) has no room left.
_NO_SPACE = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)


class DiskFullError(RuntimeError):
    """A file could not be written for lack of space; what was written before is intact."""


def atomic_write_bytes(path: Path, write) -> None:
    """Write a file through ``write(fileobj)`` so that it appears whole or not at all.

    Raises:
        DiskFullError: no space was left; the old file, if any, is untouched and no
            temporary file is left behind.
    """
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.fchmod(fd, _FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        crash_point("file-write")
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException as error:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(error, OSError) and error.errno in _NO_SPACE:
            raise DiskFullError(
                f"No space left to write {str(path)!r} ({error.strerror}); free space in {str(path.parent)!r} and "
                "run the command again (fit with --ckpt_path last): everything written before is kept."
            ) from error
        raise


def policy_checkpoints(path: str | Path) -> list[Path]:
    """The checkpoints a run's ``policy.json`` names, as paths beside it (``evaluate --ckpt_path`` reads them)."""
    path = Path(path)
    try:
        names = json.loads(path.read_text())["checkpoints"]
        if not (isinstance(names, list) and names and all(isinstance(n, str) and n for n in names)):
            raise ValueError
    except FileNotFoundError:
        raise FileNotFoundError(
            f"Policy file {str(path)!r} does not exist: fit writes it after a run's last round (a run fitted "
            "before policy files existed has none; pass its best.ckpt)."
        ) from None
    except (ValueError, KeyError, TypeError):
        raise ValueError(
            f'{str(path)!r} is not a run\'s policy file: it must be JSON with a non-empty "checkpoints" list of '
            "checkpoint names (what fit writes as checkpoints/policy.json)."
        ) from None
    return [path.parent / name for name in names]


def remove_unfinished_writes(folder: Path, name: str = "*") -> None:
    """Delete what ``atomic_write_bytes`` leaves when killed mid-write: ``.NAME.<random>.tmp`` files."""
    for path in folder.glob(f".{name}.*.tmp"):
        path.unlink(missing_ok=True)


class RunLockedError(RuntimeError):
    """Another process is writing the run folder."""


class RunLock:
    """An exclusive lock on a run folder, held for the life of the process that takes it.

    An ``flock`` on ``FOLDER/.lock``: the kernel drops it when the process ends,
    however it ends (SIGKILL included), so a crash never leaves a stale lock. The
    file holds the holder's PID, so the refusal can name it.
    """

    def __init__(self, folder: str | Path, advice: str = "or pass another --trainer.default_root_dir") -> None:
        self.folder = Path(folder)
        self.advice = advice
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunLockedError(
                f"The run folder {str(self.folder)!r} is in use by process {holder}; wait for it to end, {self.advice}."
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()

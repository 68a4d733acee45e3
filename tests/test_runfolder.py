"""One writer per run folder: a second is refused at once, and a killed holder leaves no stale lock."""

import os
import signal
import stat
import subprocess
import sys

import pytest

from dagger_lightning.runfolder import LOCK_FILE, RunLock, RunLockedError

HOLD = "import sys, time; from dagger_lightning.runfolder import RunLock; RunLock(sys.argv[1]).acquire(); print('held', flush=True); time.sleep(600)"  # noqa: E501


def _holder(folder):
    process = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "held"
    return process


def test_second_writer_is_refused_naming_folder_and_process_and_a_kill_frees_it(tmp_path):
    holder = _holder(tmp_path)
    try:
        with pytest.raises(RunLockedError) as refused:
            RunLock(tmp_path).acquire()
        assert str(tmp_path) in str(refused.value) and f"process {holder.pid}" in str(refused.value)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with RunLock(tmp_path):  # the kernel dropped the dead holder's lock: nothing stale to clean up
        assert (tmp_path / LOCK_FILE).read_text().strip().isdigit()
    RunLock(tmp_path).acquire().release()


def test_fit_into_a_folder_in_use_is_refused_at_once(tmp_path):
    holder = _holder(tmp_path)
    try:
        done = subprocess.run([sys.executable, "-m", "dagger_lightning", "fit", "--config", "configs/quickstart.yaml",
                               "--trainer.default_root_dir", str(tmp_path)], capture_output=True, text=True,
                              timeout=300)  # fmt: skip
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: The run folder") and f"process {holder.pid}" in last, last
    assert not (tmp_path / "data").exists() and not (tmp_path / "checkpoints").exists()  # nothing was started


def test_sweep_into_a_folder_in_use_is_refused(tmp_path):
    holder = _holder(tmp_path)
    try:
        done = subprocess.run([sys.executable, "-m", "dagger_lightning", "sweep", "--quick", "--output", str(tmp_path)],
                              capture_output=True, text=True, timeout=300)  # fmt: skip
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert done.returncode == 2 and "is in use by process" in done.stderr


def test_atomic_writes_get_the_mode_open_gives_not_mkstemps_0600(tmp_path):
    from dagger_lightning.runfolder import atomic_write_bytes

    path = tmp_path / "history.json"
    atomic_write_bytes(path, lambda f: f.write(b"{}"))
    path.with_name("plain.json").write_bytes(b"{}")  # under the same umask as the module saw at import
    assert stat.S_IMODE(path.stat().st_mode) == stat.S_IMODE(path.with_name("plain.json").stat().st_mode)
    assert stat.S_IMODE(path.stat().st_mode) & 0o044 or os.umask(os.umask(0)) & 0o044  # readable unless umask says no

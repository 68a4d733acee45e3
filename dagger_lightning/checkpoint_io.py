"""Checkpoints that appear whole or not at all.

Lightning's ``TorchCheckpointIO`` writes through an fsspec transaction whose
local temp file lives in the system temp folder and is moved (copied, across
file systems) without fsync, so a kill can leave a truncated ``last.ckpt``. This
plugin writes next to the target, fsyncs and renames, as the data store does,
and loads weights-only: a checkpoint holds tensors and plain values, so nothing
in it is ever unpickled as an object.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from dagger_lightning.runfolder import atomic_write_bytes


class AtomicCheckpointIO(TorchCheckpointIO):
    """``TorchCheckpointIO`` with a same-folder temp file, fsync and rename, and weights-only loads."""

    def load_checkpoint(self, path, map_location: Any = None, weights_only: bool | None = None) -> dict[str, Any]:
        return super().load_checkpoint(path, map_location=map_location, weights_only=weights_only is not False)

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"AtomicCheckpointIO takes no storage_options, got {storage_options!r}.")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        buffer = io.BytesIO()
        torch.save(checkpoint, buffer)
        atomic_write_bytes(path, lambda f: f.write(buffer.getbuffer()))

"""``AggregatedDataModule``: serves the growing aggregate D to the Trainer.

Loaders are rebuilt every ``epochs_per_round`` epochs (the DAgger callback sets
``Trainer.reload_dataloaders_every_n_epochs``), so each round trains on all data
collected so far. Frames stay uint8 until the batch reaches the model.
The train/validation split is by episode, never by frame: every
``val_every``-th episode, in the store's append order, is held out, so the split
is stable as D grows.
"""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from dagger_lightning.data.store import AggregateStore, DataIntegrityError
from dagger_lightning.runfolder import DATA_DIRNAME


class AggregateDataset(Dataset):
    """Rows of the store's shards, addressed by global row numbers.

    Frames are read row by row with positioned reads (``os.pread``) at the offsets
    of the memory-mapped arrays rather than through the mapping itself: the pages
    stay in the OS cache, not in this process, so its memory stays flat however
    large the aggregate grows (a mapping counts every page it has touched).

    Args:
        arrays: (frames, meta) per shard, as ``AggregateStore.open`` returns.
        rows: global row numbers this dataset serves.
        heads: how many label columns the model uses.
    """

    def __init__(self, arrays: list[tuple[np.ndarray, np.ndarray]], rows: np.ndarray, heads: int) -> None:
        self.arrays = arrays
        self.rows = rows
        self.heads = heads
        self.starts = np.cumsum([0] + [len(m) for _, m in arrays])
        # (path, byte offset of row 0, frame shape, bytes per frame) per shard, fixed per dataset.
        self._files = [
            (frames.filename, frames.offset, frames.shape[1:], int(np.prod(frames.shape[1:]))) for frames, _ in arrays
        ]
        self._fds: dict[int, int] = {}

    def _fd(self, shard: int) -> int:
        fd = self._fds.get(shard)
        if fd is None:  # opened lazily, so that each DataLoader worker has its own
            fd = self._fds[shard] = os.open(self._files[shard][0], os.O_RDONLY)
        return fd

    def _frame(self, shard: int, local: int) -> np.ndarray:
        _, offset, shape, size = self._files[shard]
        data = os.pread(self._fd(shard), size, offset + local * size)
        return np.frombuffer(data, dtype=np.uint8).reshape(shape)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_fds"] = {}
        return state

    def __del__(self) -> None:
        for fd in getattr(self, "_fds", {}).values():
            os.close(fd)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        row = int(self.rows[index])
        shard = int(np.searchsorted(self.starts, row, side="right")) - 1
        meta = self.arrays[shard][1]
        local = row - int(self.starts[shard])
        record = meta[local]
        return {
            "frames": torch.from_numpy(self._frame(shard, local).copy()),
            "labels": torch.from_numpy(np.array(record["label"][: self.heads])),
            "actions": torch.from_numpy(np.array(record["expert_action"])),
        }

    def read_batch(self, indices: list[int]) -> dict[str, torch.Tensor]:
        """The samples at ``indices`` as one batch, as ``default_collate`` would stack them:
        each frame read straight into the batch's array, the labels gathered per shard
        (11 against 27 us a sample through ``__getitem__`` and the collate, one core)."""
        rows = self.rows[np.asarray(indices, dtype=np.int64)]
        shards = np.searchsorted(self.starts, rows, side="right") - 1
        local = rows - self.starts[shards]
        meta_dtype = self.arrays[0][1].dtype
        frames = np.empty((len(rows), *self._files[0][2]), dtype=np.uint8)
        labels = np.empty((len(rows), self.heads), dtype=meta_dtype["label"].base)
        actions = np.empty((len(rows), *meta_dtype["expert_action"].shape), dtype=meta_dtype["expert_action"].base)
        for shard in np.unique(shards).tolist():
            picked = np.flatnonzero(shards == shard)
            records = self.arrays[shard][1][local[picked]]
            labels[picked] = records["label"][:, : self.heads]
            actions[picked] = records["expert_action"]
            _, offset, _, size = self._files[shard]
            fd = self._fd(shard)
            for i, row in zip(picked.tolist(), local[picked].tolist()):
                if os.preadv(fd, [frames[i]], offset + row * size) != size:
                    raise DataIntegrityError(f"Data file {self._files[shard][0]!r} ended inside row {row}.")
        return {"frames": torch.from_numpy(frames), "labels": torch.from_numpy(labels),
                "actions": torch.from_numpy(actions)}  # fmt: skip


class _BatchReads(AggregateDataset):
    """The datamodule's dataset: its DataLoader fetches each batch with one ``read_batch``
    (``__getitems__``), and ``_as_batched`` passes it through the collate step."""

    __getitems__ = AggregateDataset.read_batch


def _as_batched(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return batch


class EpochShuffleSampler(Sampler[int]):
    """A random permutation drawn from ``(seed, epoch)`` alone.

    ``torch``'s ``RandomSampler`` draws its permutation from the global RNG, whose
    state after a resume is not the state an uninterrupted run had; this one
    gives epoch ``e`` the same order either way. Lightning calls ``set_epoch``
    before every epoch.
    """

    def __init__(self, size: int, seed: int) -> None:
        self.size = size
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.size

    def __iter__(self):
        return iter(np.random.default_rng([self.seed, self.epoch]).permutation(self.size).tolist())


class AggregatedDataModule(L.LightningDataModule):
    """The DAgger aggregate as a LightningDataModule.

    Args:
        data_dir: the store's folder; default ``<trainer.default_root_dir>/data``.
        batch_size: samples per batch.
        num_workers: DataLoader worker processes (0 loads in the main process).
        val_every: every ``val_every``-th episode is held out of training for the
            validation loss and accuracy (>= 2); 0 trains on all of D, as DAgger
            specifies, and leaves model selection to the validation rollouts.
        seed: seed of the training order (epoch e's shuffle depends on it and e only);
            default: the ``seed_everything`` seed.
        minari_dataset: a local Minari dataset id (96x96x3 frames, CarRacing's action
            box): its episodes are D_0, imported instead of round 0's expert rollouts
            (``data/minari_io.py``). With ``--dagger.rounds 1`` that is behaviour
            cloning from the dataset; later rounds are DAgger's as usual.
    """

    def __init__(
        self,
        data_dir: str | None = None,
        batch_size: int = 64,
        num_workers: int = 0,
        val_every: int = 10,
        seed: int | None = None,
        minari_dataset: str | None = None,
    ) -> None:
        super().__init__()
        if batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}.")
        if num_workers < 0:
            raise ValueError(f"num_workers must be at least 0, got {num_workers}.")
        if val_every < 2 and val_every != 0:
            raise ValueError(
                f"val_every must be 0 (train on all of D, no held-out episodes) or at least 2, got {val_every}."
            )
        self.data_dir = data_dir
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.val_every = val_every
        self.seed = seed
        self.minari_dataset = minari_dataset or None
        self.store: AggregateStore | None = None

    def setup(self, stage: str | None = None) -> None:
        if self.store is not None:
            return
        root = Path(self.data_dir) if self.data_dir else Path(self.trainer.default_root_dir) / DATA_DIRNAME
        module = getattr(self.trainer, "lightning_module", None)
        action_set = asdict(module.action_set) if hasattr(module, "action_set") else None
        if self.minari_dataset is not None and not any(root.glob("manifest-rank*.json")):
            from dagger_lightning.data.minari_io import load_checked

            load_checked(self.minari_dataset)  # a fresh run: refused before anything is written
        self.store = AggregateStore(root, action_set=action_set)

    def _split(
        self,
    ) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray, np.ndarray]:
        assert self.store is not None, "setup() first"
        arrays = self.store.open()
        episodes = np.concatenate([m["seed"] for _, m in arrays]) if arrays else np.zeros(0, np.int64)
        # Episode ordinals in append order: a new id starts wherever the id changes.
        change = np.ones(len(episodes), dtype=bool)
        change[1:] = episodes[1:] != episodes[:-1]
        ordinal = np.cumsum(change) - 1
        if self.val_every == 0:
            held_out = np.zeros(len(episodes), dtype=bool)
        else:
            held_out = ordinal % self.val_every == self.val_every - 1
        rows = np.arange(len(episodes))
        return arrays, rows[~held_out], rows[held_out]

    def _heads(self) -> int:
        module = self.trainer.lightning_module if self.trainer else None
        return len(module.action_set.head_sizes) if module is not None else 2

    def _loader(self, rows: np.ndarray, arrays, shuffle: bool) -> DataLoader:
        seed = self.seed if self.seed is not None else int(os.environ.get("PL_GLOBAL_SEED", 0))
        return DataLoader(
            _BatchReads(arrays, rows, self._heads()),
            batch_size=self.batch_size,
            sampler=EpochShuffleSampler(len(rows), seed) if shuffle else None,
            num_workers=self.num_workers,
            persistent_workers=False,
            drop_last=False,
            collate_fn=_as_batched,  # read_batch stacked it already
        )

    def train_dataloader(self) -> DataLoader:
        arrays, train, _ = self._split()
        if len(train) == 0:
            raise RuntimeError(f"The aggregate in {str(self.store.root)!r} holds no training data yet.")
        return self._loader(train, arrays, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        arrays, _, val = self._split()
        return self._loader(val, arrays, shuffle=False)

    def state_dict(self) -> dict[str, Any]:
        return {"data_dir": str(self.store.root) if self.store else self.data_dir}

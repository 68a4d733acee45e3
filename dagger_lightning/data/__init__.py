"""The on-disk aggregate of expert-labelled states and its LightningDataModule.

The datamodule (and with it torch and Lightning) is imported on first use, so
the rollout workers, which only need ``EpisodeRecord``, start without them.
"""

from dagger_lightning.data.store import (
    META_DTYPE,
    AggregateStore,
    DataIntegrityError,
    EpisodeRecord,
)

_DATAMODULE_NAMES = ("DATA_DIRNAME", "AggregateDataset", "AggregatedDataModule", "EpochShuffleSampler")

__all__ = [
    "DATA_DIRNAME",
    "META_DTYPE",
    "AggregateDataset",
    "AggregateStore",
    "AggregatedDataModule",
    "DataIntegrityError",
    "EpisodeRecord",
    "EpochShuffleSampler",
]


def __getattr__(name: str):
    if name in _DATAMODULE_NAMES:
        from dagger_lightning.data import datamodule

        return getattr(datamodule, name)
    raise AttributeError(f"module 'dagger_lightning.data' has no attribute {name!r}")

"""The on-disk aggregate of expert-labelled states and its LightningDataModule."""

from dagger_lightning.data.datamodule import (
    DATA_DIRNAME,
    AggregateDataset,
    AggregatedDataModule,
)
from dagger_lightning.data.store import (
    META_DTYPE,
    AggregateStore,
    DataIntegrityError,
    EpisodeRecord,
)

__all__ = [
    "DATA_DIRNAME",
    "META_DTYPE",
    "AggregateDataset",
    "AggregateStore",
    "AggregatedDataModule",
    "DataIntegrityError",
    "EpisodeRecord",
]

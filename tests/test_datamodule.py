"""The aggregate's split: held-out episodes for the validation loss, or all of D for training."""

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from dagger_lightning.data import AggregateDataset, AggregatedDataModule, AggregateStore
from tests.test_store import _episode


def _split(tmp_path, val_every):
    store = AggregateStore(tmp_path / "data")
    store.append([_episode(seed, length=3) for seed in range(1, 5)], round_index=0)
    dm = AggregatedDataModule(val_every=val_every)
    dm.store = store
    _, train, val = dm._split()
    return train.tolist(), val.tolist()


def test_every_nth_episode_is_held_out(tmp_path):
    train, val = _split(tmp_path, 2)
    assert val == [3, 4, 5, 9, 10, 11] and len(train) == 6  # episodes 2 and 4 of 4


def test_val_every_zero_trains_on_all_of_d(tmp_path):
    train, val = _split(tmp_path, 0)
    assert train == list(range(12)) and val == []


def test_bad_val_every_names_the_valid_values():
    with pytest.raises(ValueError, match="val_every must be 0 .* or at least 2, got 1"):
        AggregatedDataModule(val_every=1)


@pytest.mark.parametrize("heads", [1, 2])
def test_a_batch_read_at_once_is_the_batch_of_single_reads(tmp_path, heads):
    store = AggregateStore(tmp_path / "data")
    store.append([_episode(seed, length=4) for seed in range(1, 4)], round_index=0)
    store.append([_episode(seed, length=5, round_index=1) for seed in range(4, 6)], round_index=1)
    arrays = store.open()
    rows = np.array([0, 2, 5, 7, 9, 11, 12, 13, 17, 20, 21])  # rows of both shards, some skipped
    dataset = AggregateDataset(arrays, rows, heads)
    order = [10, 3, 0, 7, 4, 4, 9, 1]  # shuffled, across the shards, one row twice
    batch = dataset.read_batch(order)
    expected = default_collate([dataset[i] for i in order])
    assert batch.keys() == expected.keys()
    for key, value in expected.items():
        assert batch[key].dtype == value.dtype and torch.equal(batch[key], value), key
    loader = AggregatedDataModule(batch_size=4)._loader(rows, arrays, shuffle=False)
    assert torch.equal(next(iter(loader))["frames"], default_collate([dataset[i] for i in range(4)])["frames"])

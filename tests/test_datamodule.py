"""The aggregate's split: held-out episodes for the validation loss, or all of D for training."""

import pytest

from dagger_lightning.data import AggregatedDataModule, AggregateStore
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

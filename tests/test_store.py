import json

import numpy as np
import pytest

from dagger_lightning.data import AggregateStore, DataIntegrityError, EpisodeRecord


def _episode(seed, length=5, round_index=0):
    rng = np.random.default_rng(seed)
    return EpisodeRecord(
        frames=rng.integers(0, 255, (length, 96, 96, 3), dtype=np.uint8),
        expert_actions=rng.uniform(-1, 1, (length, 3)).astype(np.float32),
        labels=rng.integers(0, 3, (length, 2)),
        learner_acted=rng.random(length) < 0.5,
        seed=seed,
        palette="normal",
        round=round_index,
    )


def test_round_trip_memory_mapped(tmp_path):
    store = AggregateStore(tmp_path / "data")
    episodes = [_episode(1), _episode(2, 7)]
    store.append(episodes, round_index=0)
    store.append([_episode(3, 4, 1)], round_index=1)
    assert len(store) == 16 and store.num_episodes() == 3
    arrays = store.open()
    assert isinstance(arrays[0][0], np.memmap) and arrays[0][0].dtype == np.uint8
    np.testing.assert_array_equal(arrays[0][0][:5], episodes[0].frames)
    meta = arrays[0][1]
    np.testing.assert_array_equal(meta["seed"], [1] * 5 + [2] * 7)
    np.testing.assert_array_equal(meta["step"][5:], np.arange(7))
    np.testing.assert_array_equal(meta["learner_acted"][:5], episodes[0].learner_acted)
    assert arrays[1][1]["round"].tolist() == [1] * 4


def test_altered_or_truncated_file_is_detected(tmp_path):
    store = AggregateStore(tmp_path)
    store.append([_episode(1)], round_index=0)
    frames = next(tmp_path.glob("*.frames.npy"))
    data = bytearray(frames.read_bytes())
    data[-1] ^= 0xFF
    frames.write_bytes(bytes(data))
    with pytest.raises(DataIntegrityError, match="fails its checksum"):
        AggregateStore(tmp_path).open()
    frames.write_bytes(bytes(data[:-100]))
    with pytest.raises(DataIntegrityError, match="truncated"):
        AggregateStore(tmp_path).open()


def test_uncommitted_files_are_ignored_and_swept(tmp_path):
    store = AggregateStore(tmp_path)
    store.append([_episode(1)], round_index=0)
    (tmp_path / "r001-k00-e0001.frames.npy").write_bytes(b"half a shard")
    (tmp_path / ".manifest-rank00.json.abc.tmp").write_text("{")
    assert len(store) == 5
    store.sweep()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "manifest-rank00.json",
        "r000-k00-e0000.frames.npy",
        "r000-k00-e0000.meta.npy",
    ]


def test_keep_only_drops_shards_past_a_checkpoint(tmp_path):
    store = AggregateStore(tmp_path)
    first = store.append([_episode(1)], round_index=0)
    store.append([_episode(2)], round_index=1)
    store.keep_only([first["name"]])
    assert [s["name"] for s in store.shards()] == [first["name"]]
    assert len(list(tmp_path.glob("*.npy"))) == 2


def test_meta_has_no_pickled_objects(tmp_path):
    store = AggregateStore(tmp_path)
    store.append([_episode(1)], round_index=0)
    for path in tmp_path.glob("*.npy"):
        np.load(path, allow_pickle=False)  # raises if an object array were stored
    manifest = json.loads((tmp_path / "manifest-rank00.json").read_text())
    assert len(manifest["shards"][0]["files"]["frames"]["sha256"]) == 64


def test_other_action_set_is_refused(tmp_path):
    AggregateStore(tmp_path, action_set={"mode": "factorised"}).append([_episode(1)], round_index=0)
    with pytest.raises(ValueError, match="was labelled with action set"):
        AggregateStore(tmp_path, action_set={"mode": "steering-only"}).shards()


def test_an_action_set_with_several_gas_levels_reads_its_own_data(tmp_path):
    # ActionSet keeps levels as a tuple; the manifest's JSON gives them back as a list.
    action_set = {"mode": "factorised", "steering_buckets": 21, "gas": (0.5, 1.0), "brake": 0.4}
    AggregateStore(tmp_path, action_set=action_set).append([_episode(1)], round_index=0)
    assert len(AggregateStore(tmp_path, action_set=action_set).shards()) == 1
    with pytest.raises(ValueError, match="was labelled with action set"):
        AggregateStore(tmp_path, action_set={**action_set, "gas": (0.5, 0.9)}).shards()


def test_an_episode_is_committed_once(tmp_path):
    store = AggregateStore(tmp_path)
    store.append([_episode(1)], round_index=0, episode_index=3)
    with pytest.raises(ValueError, match="r000-k00-e0003.*already committed"):
        store.append([_episode(1)], round_index=0, episode_index=3)
    assert len(store) == 5

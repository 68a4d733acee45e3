"""The aggregate in Minari's format: ``export`` a run's D, and train from any Minari dataset.

A Minari episode holds T + 1 observations, T actions, rewards, terminations and
truncations. One stored episode becomes one Minari episode:

- ``observations``: the stored frames, then the observation after the last step;
- ``actions``: the expert's continuous ``[steer, gas, brake]`` at each frame (the
  labels, not always what was executed: ``infos["learner_acted"]`` says where the
  learner drove instead);
- ``rewards``: the env's reward for each stored step;
- ``infos`` (T + 1 entries, one per observation): ``learner_acted``, ``step`` (the
  step of the episode; a gated method such as HG-DAgger stores only the steps the
  expert labelled, so consecutive observations are not always consecutive frames)
  and ``round``; the last observation's ``step`` is the episode's length, the
  step after its last one;
- the episode's ``seed`` and ``options`` (``{"palette": ...}``): what ``env.reset``
  of ``dagger_lightning.envs.make_env`` takes to drive the same track again.

Frames are stored losslessly (Minari's default JPEG encoding is off). Minari is an
optional extra: ``pip install -e ".[minari]"``.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from dagger_lightning import __version__
from dagger_lightning.actions import ActionSet
from dagger_lightning.data.store import AggregateStore, EpisodeRecord, StoredEpisode
from dagger_lightning.envs.car_racing import ENV_ID, FRAME_SHAPE
from dagger_lightning.runfolder import DATA_DIRNAME, HISTORY_FILE, RunLock

ACTION_LOW = (-1.0, 0.0, 0.0)
ACTION_HIGH = (1.0, 1.0, 1.0)
IMPORTED_PALETTE = "minari"  # the palette column of imported episodes that name none


def _minari():
    try:
        import minari
    except ImportError as error:
        raise RuntimeError(
            'Minari is not installed; install the extra with `pip install -e ".[minari]"` (make install does).'
        ) from error
    return minari


def spaces():
    """CarRacing's observation and action spaces, as the exported datasets declare them."""
    import gymnasium as gym

    observation = gym.spaces.Box(0, 255, FRAME_SHAPE, np.uint8)
    action = gym.spaces.Box(np.array(ACTION_LOW, np.float32), np.array(ACTION_HIGH, np.float32), dtype=np.float32)
    return observation, action


# -- export ------------------------------------------------------------------------
def _buffer(episode: StoredEpisode, index: int):
    from minari.data_collector import EpisodeBuffer

    meta = episode.meta
    steps = np.asarray(meta["step"], dtype=np.int64)
    t = len(meta)
    terminated = np.zeros(t, dtype=bool)
    truncated = np.zeros(t, dtype=bool)
    (terminated if episode.terminated else truncated)[-1] = True
    return EpisodeBuffer(
        id=index,
        seed=int(meta["seed"][0]) if meta["seed"][0] >= 0 else None,  # < 0: imported, no track seed known
        options={"palette": meta["palette"][0].decode()},
        observations=np.concatenate([episode.frames, episode.final_frame[None]]),
        actions=np.asarray(meta["expert_action"], dtype=np.float32),
        rewards=np.asarray(meta["reward"], dtype=np.float64).tolist(),
        terminations=terminated.tolist(),
        truncations=truncated.tolist(),
        infos={
            "learner_acted": np.append(meta["learner_acted"].astype(bool), False),
            # The last observation follows the episode's last step, labelled or not.
            "step": np.append(steps, episode.length if episode.length is not None else steps[-1] + 1),
            "round": np.full(t + 1, int(meta["round"][0]), dtype=np.int64),
        },
    )


def _buffers(episodes: list[StoredEpisode], progress: bool) -> Iterator:
    from tqdm import tqdm

    for index, episode in enumerate(tqdm(episodes, desc="export", unit="ep", disable=not progress)):
        yield _buffer(episode, index)


def _description(run: Path, history: dict[str, Any], rows: int, episodes: int) -> str:
    dagger = history.get("dagger", {})
    palettes = dagger.get("palette", "normal")
    return (
        f"The DAgger aggregate of the dagger_lightning run {run.name!r}: {episodes} episodes, {rows} states of "
        f"CarRacing-v3 (gymnasium) on palette(s) {palettes}, method {dagger.get('method', 'dagger')}, "
        f"{dagger.get('rounds', '?')} rounds. Actions are the labels of a PID expert that reads the simulator's "
        "state (colour-blind, so right on every palette); infos/learner_acted marks the states where the learner "
        "drove instead. Observations are lossless 96x96x3 uint8 frames; episode options hold the palette, the "
        f"seed the track. Written by dagger_lightning {__version__}."
    )


def export_run(run_dir: str | Path, dataset_id: str, *, force: bool = False, progress: bool = True) -> dict:
    """Write ``run_dir``'s aggregate as the Minari dataset ``dataset_id``; a summary (path, size, counts)."""
    run = Path(run_dir)
    store_root = run / DATA_DIRNAME
    if not run.is_dir():
        raise FileNotFoundError(f"Run folder {str(run)!r} does not exist; pass a folder `fit` wrote.")
    if not any(store_root.glob("manifest-rank*.json")):
        raise FileNotFoundError(f"Run folder {str(run)!r} holds no aggregate ({str(store_root)!r} has no manifest).")
    minari = _minari()
    import gymnasium as gym
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except ValueError as error:
        raise ValueError(f"--dataset-id {dataset_id!r} is not a Minari id ({error}); use NAMESPACE/NAME-v0.") from None
    lock = RunLock(run, advice="then export").acquire()  # nobody may append while we read
    try:
        episodes = list(AggregateStore(store_root).episodes())
        old = next((e.shard for e in episodes if e.final_frame is None or "reward" not in e.meta.dtype.names), None)
        if old is not None:
            raise ValueError(
                f"Shard {old!r} in {str(store_root)!r} was written by an older dagger_lightning that kept no final "
                "observations or rewards, which a Minari episode needs; collect the run again to export it."
            )
        if dataset_id in minari.list_local_datasets():
            if not force:
                raise ValueError(
                    f"A Minari dataset {dataset_id!r} exists already; pass another --dataset-id, or --force to "
                    "replace it."
                )
            minari.delete_dataset(dataset_id)
        history_file = run / HISTORY_FILE
        history = json.loads(history_file.read_text()) if history_file.is_file() else {}
        observation_space, action_space = spaces()
        rows = sum(len(e.meta) for e in episodes)
        with warnings.catch_warnings():  # minari warns of every optional field left unset (e-mail, permalink)
            warnings.simplefilter("ignore", UserWarning)
            dataset = minari.create_dataset_from_buffers(
                dataset_id,
                _buffers(episodes, progress),
                env=gym.spec(ENV_ID),
                observation_space=observation_space,
                action_space=action_space,
                algorithm_name=f"dagger_lightning/{history.get('dagger', {}).get('method', 'dagger')}",
                author="dagger_lightning",
                description=_description(run, history, rows, len(episodes)),
                data_format="hdf5",
                requirements=["gymnasium[box2d]>=1.0"],
                jpeg_encoding=False,
            )
    finally:
        lock.release()
    path = Path(dataset.spec.data_path).parent
    return {
        "dataset_id": dataset_id,
        "path": str(path),
        "episodes": dataset.total_episodes,
        "steps": dataset.total_steps,
        "bytes": sum(f.stat().st_size for f in path.rglob("*") if f.is_file()),
    }


# -- import ------------------------------------------------------------------------
def load_checked(dataset_id: str):
    """``minari.load_dataset(dataset_id)``, refused in one sentence unless it is CarRacing-shaped."""
    minari = _minari()
    if dataset_id not in minari.list_local_datasets():
        local = ", ".join(sorted(minari.list_local_datasets())) or "none"
        raise FileNotFoundError(
            f"--data.minari_dataset {dataset_id!r} is not a local Minari dataset (local datasets: {local}); "
            "export one with `python -m dagger_lightning export RUN_DIR --dataset-id ID` or download it with minari."
        )
    dataset = minari.load_dataset(dataset_id)
    obs, act = dataset.observation_space, dataset.action_space
    obs_ok = getattr(obs, "shape", None) == FRAME_SHAPE and getattr(obs, "dtype", None) == np.uint8
    act_ok = (
        getattr(act, "shape", None) == (3,)
        and np.allclose(getattr(act, "low", np.nan), ACTION_LOW)
        and np.allclose(getattr(act, "high", np.nan), ACTION_HIGH)
    )
    if not (obs_ok and act_ok):
        raise ValueError(
            f"Minari dataset {dataset_id!r} has observations {obs} and actions {act}; --data.minari_dataset needs "
            f"{FRAME_SHAPE} uint8 image observations and CarRacing's action box [-1, 0, 0] to [1, 1, 1]."
        )
    return dataset


def _record(episode, palette: str, action_set: ActionSet, round_index: int) -> EpisodeRecord:
    """One Minari episode as a stored one: the T observations that have an action, and their labels."""
    obs = np.asarray(episode.observations)
    actions = np.clip(np.asarray(episode.actions, dtype=np.float32), ACTION_LOW, ACTION_HIGH)
    t = len(actions)
    infos = episode.infos or {}
    learner = np.asarray(infos["learner_acted"][:t], dtype=bool) if "learner_acted" in infos else np.zeros(t, bool)
    steps = np.asarray(infos["step"][:t], dtype=np.int64) if "step" in infos else np.arange(t)
    return EpisodeRecord.labelled(
        frames=np.ascontiguousarray(obs[:t]),
        expert_actions=actions,
        labels=action_set.encode(actions),
        learner_acted=learner,
        seed=-1 - int(episode.id),  # negative: an imported episode; the id keeps it unique in the run
        palette=palette,
        round=round_index,
        steps=steps,
        rewards=np.asarray(episode.rewards, dtype=np.float32),
        final_frame=np.ascontiguousarray(obs[t]) if len(obs) > t else None,
        terminated=bool(np.asarray(episode.terminations)[-1]) if t else None,
    )


def import_dataset(
    dataset_id: str, store: AggregateStore, action_set: ActionSet, round_index: int = 0, rank: int = 0,
    progress: bool = True,
) -> int:  # fmt: skip
    """Commit every episode of a Minari dataset to ``store`` as round ``round_index``, one shard each.

    Episodes already committed (a resumed import) are skipped; returns the states added.
    """
    from tqdm import tqdm

    dataset = load_checked(dataset_id)
    committed = {s["name"] for s in store.shards()}
    added = 0
    for index in tqdm(range(dataset.total_episodes), desc=f"import {dataset_id}", unit="ep", disable=not progress):
        if store.shard_name(round_index, rank, index) in committed:
            continue
        metadata = next(iter(dataset.storage.get_episode_metadata([index])))
        options = metadata.get("options") or {}
        palette = str(options.get("palette", IMPORTED_PALETTE))[:8]  # the store's column holds 8 bytes
        record = _record(next(iter(dataset.iterate_episodes([index]))), palette, action_set, round_index)
        if len(record):
            store.append([record], round_index, rank, episode_index=index)
            added += len(record)
    return added

"""The on-disk aggregate D: append-only shards of expert-labelled states.

Layout of a store folder::

    data/
      manifest-rank00.json        the shards rank 0 has committed (one file per rank,
                                  so DDP ranks never write the same file)
      r000-k00-e0000.frames.npy   uint8 [N, 96, 96, 3] of round 0, rank 0, episode 0
      r000-k00-e0000.meta.npy     structured [N] (``META_DTYPE``), no Python objects
      r000-k00-e0000.final.npy    uint8 [E, 96, 96, 3]: each episode's last observation,
                                  the one after its final step (what a Minari export needs)

A shard becomes part of D only when its manifest entry is committed, after both
files are complete: each file is written to a temporary name, flushed to disk and
renamed, then the manifest is rewritten the same way. A crash at any moment
leaves either the old manifest or the new one; files no manifest names are
ignored and swept. Every file's SHA-256 is in the manifest and is checked before
the data is used. The DAgger callback commits every episode as its own shard the
moment it ends, so a kill loses at most the episodes still being driven; a
shard's name is its (round, rank, episode index), so an episode collected again
after a crash can never be stored twice.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from dagger_lightning.runfolder import atomic_write_bytes, remove_unfinished_writes

MANIFEST_VERSION = 1
META_DTYPE = np.dtype(
    [
        ("expert_action", "<f4", (3,)),  # the expert's continuous [steer, gas, brake]
        (
            "label",
            "<i8",
            (2,),
        ),  # class per head under the manifest's action set; -1 = no head
        ("learner_acted", "u1"),  # 1 if the learner's action was executed at this state
        ("round", "<i4"),
        ("step", "<i4"),
        ("seed", "<i8"),  # the episode's env seed, unique within a run (< 0: imported from a dataset)
        ("palette", "S8"),
        ("reward", "<f4"),  # the env's reward for the step taken at this state (NaN: not recorded)
    ]
)
_MANIFEST = re.compile(r"manifest-rank(\d+)\.json$")


class DataIntegrityError(RuntimeError):
    """A data file is missing, truncated or altered."""


def bytes_bound(episodes: int, max_steps: int, frame_shape: tuple[int, ...]) -> int:
    """The most bytes ``episodes`` stored episodes of at most ``max_steps`` states can take: each
    state's uint8 frame and metadata row, and each episode's final frame (manifests aside)."""
    frame = int(np.prod(frame_shape))
    return episodes * (max_steps * (frame + META_DTYPE.itemsize) + frame)


@dataclass(frozen=True)
class EpisodeRecord:
    """One labelled episode, ready to append.

    Attributes:
        frames: (T, 96, 96, 3) uint8 observations the policy saw.
        expert_actions: (T, 3) float32 the expert's action at each frame.
        labels: (T, 2) int64 the expert's classes (-1 where the action set has no head).
        learner_acted: (T,) bool, True where the learner's action was executed.
        seed: the env seed of the episode (also its id).
        palette: the palette it was driven on.
        round: the DAgger round that collected it.
        steps: (T,) the step of the episode at each frame; default 0 .. T-1. A gated
            method (HG-DAgger, EnsembleDAgger) labels only some steps.
        rewards: (T,) the env's reward for the step taken at each frame (None: not recorded).
        final_frame: (H, W, 3) the observation after the episode's last step (None: not kept).
        terminated: whether the episode ended by termination (lap done or off the
            playfield) rather than by its step limit; None where unknown.
        length: the steps the episode ran (more than T where only some were labelled);
            None where unknown.
    """

    frames: np.ndarray
    expert_actions: np.ndarray
    labels: np.ndarray
    learner_acted: np.ndarray
    seed: int
    palette: str
    round: int
    steps: np.ndarray | None = None
    rewards: np.ndarray | None = None
    final_frame: np.ndarray | None = None
    terminated: bool | None = None
    length: int | None = None

    def __post_init__(self) -> None:
        t = len(self.frames)
        if self.steps is None:
            object.__setattr__(self, "steps", np.arange(t))
        if self.rewards is None:
            object.__setattr__(self, "rewards", np.full(t, np.nan, dtype=np.float32))
        if self.frames.dtype != np.uint8 or self.frames.ndim != 4 or self.frames.shape[-1] != 3:
            raise ValueError(f"frames must be uint8 (T, H, W, 3), got {self.frames.dtype} {self.frames.shape}.")
        for name, shape in (
            ("expert_actions", (t, 3)),
            ("labels", (t, 2)),
            ("learner_acted", (t,)),
            ("steps", (t,)),
            ("rewards", (t,)),
        ):
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {getattr(self, name).shape}.")
        if self.final_frame is not None and self.final_frame.shape != self.frames.shape[1:]:
            raise ValueError(f"final_frame must have shape {self.frames.shape[1:]}, got {self.final_frame.shape}.")

    def __len__(self) -> int:
        return len(self.frames)

    @classmethod
    def labelled(cls, *, labels: np.ndarray, **fields: Any) -> EpisodeRecord:
        """A record from an action set's labels (T, heads): padded to the store's two heads with -1."""
        padded = np.full((len(labels), 2), -1, dtype=np.int64)
        padded[:, : labels.shape[1]] = labels
        return cls(labels=padded, **fields)


class StoredEpisode(NamedTuple):
    """One episode as the store holds it (``AggregateStore.episodes``)."""

    shard: str
    frames: np.ndarray  # (T, 96, 96, 3) uint8
    meta: np.ndarray  # (T,) META_DTYPE (older stores lack "reward" and have an "episode" copy of "seed")
    final_frame: np.ndarray | None  # the observation after the last step; None in older stores
    terminated: bool | None  # None in older stores
    length: int | None  # the steps the episode ran; None in older stores


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


class _HashingWriter:
    """A write-only file wrapper that hashes and counts what passes through it,
    so a shard's SHA-256 and size come from the write itself, not a second read."""

    def __init__(self) -> None:
        self.f = None
        self.digest = hashlib.sha256()
        self.bytes = 0

    def wrap(self, f) -> _HashingWriter:
        self.f = f
        return self

    def write(self, data) -> int:
        self.digest.update(data)
        self.bytes += memoryview(data).nbytes
        return self.f.write(data)


def _write_frames(f, blocks: list[np.ndarray]) -> None:
    """Write uint8 frame blocks (T_i, H, W, 3) as one .npy array, block by block.

    Streaming avoids concatenating a round's frames in memory (a second copy of
    ~27 kB per state), which used to set the process's peak.
    """
    shape = (sum(len(b) for b in blocks), *blocks[0].shape[1:])
    header = {"descr": np.lib.format.dtype_to_descr(np.dtype(np.uint8)), "fortran_order": False, "shape": shape}
    np.lib.format.write_array_header_1_0(f, header)
    for block in blocks:
        f.write(memoryview(np.ascontiguousarray(block)).cast("B"))


class AggregateStore:
    """Append-only, checksummed, memory-mapped store of labelled states.

    Args:
        root: the store's folder (created if missing).
        action_set: a dict describing the action set the labels use; a store keeps
            one, and appending under another is refused.
    """

    def __init__(self, root: str | Path, action_set: dict[str, Any] | None = None) -> None:
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise NotADirectoryError(f"Data folder {str(self.root)!r} is a file; pass a folder.")
        self.root.mkdir(parents=True, exist_ok=True)
        # As its manifest holds it: JSON reads a tuple of gas or brake levels back as a list.
        self.action_set = None if action_set is None else json.loads(json.dumps(action_set))
        self._verified: set[str] = set()

    def free_bytes(self) -> int:
        """Bytes free on the disk that holds the store."""
        return shutil.disk_usage(self.root).free

    # -- manifest ----------------------------------------------------------------
    def _manifest_path(self, rank: int) -> Path:
        return self.root / f"manifest-rank{rank:02d}.json"

    def _read_manifest(self, path: Path) -> dict[str, Any]:
        try:
            manifest = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise DataIntegrityError(
                f"Manifest {str(path)!r} is unreadable ({error}); restore it or delete the data folder to start over."
            ) from error
        if manifest.get("version") != MANIFEST_VERSION or not isinstance(manifest.get("shards"), list):
            raise DataIntegrityError(
                f"Manifest {str(path)!r} is not a dagger_lightning manifest (version {MANIFEST_VERSION})."
            )
        return manifest

    def _write_manifest(self, rank: int, shards: list[dict[str, Any]]) -> None:
        body = {
            "version": MANIFEST_VERSION,
            "action_set": self.action_set,
            "shards": shards,
        }
        data = json.dumps(body, indent=1).encode()
        atomic_write_bytes(self._manifest_path(rank), lambda f: f.write(data))

    def shards(self) -> list[dict[str, Any]]:
        """Committed shards of every rank, in (round, rank, sequence) order."""
        shards = []
        for path in sorted(self.root.glob("manifest-rank*.json")):
            if not _MANIFEST.search(path.name):
                continue
            manifest = self._read_manifest(path)
            if self.action_set is not None and manifest.get("action_set") not in (
                None,
                self.action_set,
            ):
                raise ValueError(
                    f"Data in {str(self.root)!r} was labelled with action set {manifest['action_set']}, "
                    f"but this run uses {self.action_set}; use another --trainer.default_root_dir."
                )
            shards.extend(manifest["shards"])
        return sorted(shards, key=lambda s: (s["round"], s["rank"], s["name"]))

    def __len__(self) -> int:
        return sum(s["rows"] for s in self.shards())

    def num_episodes(self) -> int:
        return sum(s["episodes"] for s in self.shards())

    # -- writing -----------------------------------------------------------------
    @staticmethod
    def shard_name(round_index: int, rank: int, episode_index: int) -> str:
        """The name of the shard that starts with a round's ``episode_index``-th episode."""
        return f"r{round_index:03d}-k{rank:02d}-e{episode_index:04d}"

    @staticmethod
    def human_shard_name(round_index: int, episode_index: int) -> str:
        """The name of a shard a human drove (``drive``) before round ``round_index``."""
        return f"r{round_index:03d}-k00-h{episode_index:04d}"

    def append(
        self, episodes: list[EpisodeRecord], round_index: int, rank: int = 0, episode_index: int = 0,
        human: bool = False,
    ) -> dict[str, Any] | None:  # fmt: skip
        """Write ``episodes`` as one shard and commit it; returns the manifest entry.

        Args:
            episodes: the shard's episodes, in order.
            round_index: the DAgger round that collected them.
            rank: the writing process's rank (its own manifest).
            episode_index: index of the first episode within its round and rank;
                with the round and rank it names the shard, so a second commit of
                the same episode is refused.
            human: a human's takeover segments (``drive``, rank 0's manifest): kept when
                ``fit --ckpt_path`` resumes, which forgets other shards its checkpoint lacks.
        """
        if not episodes:
            return None
        manifest = self._manifest_path(rank)
        mine = self._read_manifest(manifest)["shards"] if manifest.is_file() else []  # only this rank's
        name = self.human_shard_name(round_index, episode_index) if human else self.shard_name(
            round_index, rank, episode_index)  # fmt: skip
        if any(s["name"] == name for s in mine):
            raise ValueError(f"Shard {name!r} is already committed in {str(self.root)!r}; an episode is stored once.")
        total = sum(len(e) for e in episodes)
        meta = np.zeros(total, dtype=META_DTYPE)
        offset = 0
        for e in episodes:
            span = slice(offset, offset + len(e))
            meta["expert_action"][span] = e.expert_actions
            meta["label"][span] = e.labels
            meta["learner_acted"][span] = e.learner_acted
            meta["round"][span] = e.round
            meta["step"][span] = e.steps
            meta["seed"][span] = e.seed
            meta["palette"][span] = e.palette.encode()
            meta["reward"][span] = e.rewards
            offset += len(e)
        files = {}
        writers = [
            ("frames", lambda f: _write_frames(f, [e.frames for e in episodes])),
            ("meta", lambda f: np.save(f, meta, allow_pickle=False)),
        ]
        if all(e.final_frame is not None for e in episodes):
            writers.append(("final", lambda f: _write_frames(f, [e.final_frame[None] for e in episodes])))
        for kind, write in writers:
            path = self.root / f"{name}.{kind}.npy"
            hashing = _HashingWriter()
            atomic_write_bytes(path, lambda f, write=write, hashing=hashing: write(hashing.wrap(f)))
            files[kind] = {"file": path.name, "sha256": hashing.digest.hexdigest(), "bytes": hashing.bytes}
        entry = {
            "name": name,
            "round": round_index,
            "rank": rank,
            "rows": total,
            "episodes": len(episodes),
            "seeds": [int(e.seed) for e in episodes],
            "files": files,
        }
        if all(e.terminated is not None for e in episodes):
            entry["terminated"] = [bool(e.terminated) for e in episodes]
        if all(e.length is not None for e in episodes):
            entry["lengths"] = [int(e.length) for e in episodes]
        if human:
            entry["source"] = "human"
        self._write_manifest(rank, [*mine, entry])
        return entry

    def keep_only(self, names: list[str]) -> None:
        """Forget committed shards not in ``names`` (resume to a checkpoint's aggregate)."""
        keep = set(names)
        for path in sorted(self.root.glob("manifest-rank*.json")):
            match = _MANIFEST.search(path.name)
            if not match:
                continue
            shards = self._read_manifest(path)["shards"]
            kept = [s for s in shards if s["name"] in keep]
            if len(kept) != len(shards):
                self._write_manifest(int(match.group(1)), kept)
        self.sweep()

    def sweep(self) -> None:
        """Delete temporary files and shard files no manifest names."""
        remove_unfinished_writes(self.root)
        named = {f["file"] for s in self.shards() for f in s["files"].values()}
        for path in self.root.glob("*.npy"):
            if path.name not in named:
                path.unlink(missing_ok=True)

    # -- reading -----------------------------------------------------------------
    def verify(self, shards: list[dict[str, Any]] | None = None) -> None:
        """Check every file's size and checksum; raise ``DataIntegrityError`` naming the first bad one."""
        for shard in self.shards() if shards is None else shards:
            for info in shard["files"].values():
                if info["file"] in self._verified:
                    continue
                path = self.root / info["file"]
                advice = "delete the data folder (or restore the file) and run again"
                if not path.is_file():
                    raise DataIntegrityError(f"Data file {str(path)!r} is missing; {advice}.")
                if path.stat().st_size != info["bytes"]:
                    raise DataIntegrityError(
                        f"Data file {str(path)!r} is truncated or altered "
                        f"({path.stat().st_size} bytes, expected {info['bytes']}); {advice}."
                    )
                if _sha256(path) != info["sha256"]:
                    raise DataIntegrityError(f"Data file {str(path)!r} fails its checksum; {advice}.")
                self._verified.add(info["file"])

    def open(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Verified (frames, meta) arrays per shard, memory-mapped read-only."""
        shards = self.shards()
        self.verify(shards)
        arrays = []
        for shard in shards:
            frames = np.load(
                self.root / shard["files"]["frames"]["file"],
                mmap_mode="r",
                allow_pickle=False,
            )
            meta = np.load(
                self.root / shard["files"]["meta"]["file"],
                mmap_mode="r",
                allow_pickle=False,
            )
            arrays.append((frames, meta))
        return arrays

    def episodes(self) -> Iterator[StoredEpisode]:
        """Every stored episode in append order, its arrays memory-mapped read-only (verified first)."""
        shards = self.shards()
        self.verify(shards)
        for shard in shards:
            files = shard["files"]
            frames, meta = (np.load(self.root / files[k]["file"], mmap_mode="r", allow_pickle=False)
                            for k in ("frames", "meta"))  # fmt: skip
            final = np.load(self.root / files["final"]["file"], mmap_mode="r") if "final" in files else None
            terminated, lengths = shard.get("terminated"), shard.get("lengths")
            # An episode's rows are contiguous, one seed each: the bounds are where the seed changes.
            bounds = [0, *(np.flatnonzero(np.diff(meta["seed"])) + 1).tolist(), len(meta)]
            for i, (start, end) in enumerate(zip(bounds, bounds[1:])):
                yield StoredEpisode(
                    shard["name"], frames[start:end], meta[start:end],
                    None if final is None else final[i], None if terminated is None else bool(terminated[i]),
                    None if lengths is None else int(lengths[i]),
                )  # fmt: skip

    def round_counts(self, round_index: int) -> tuple[int, int]:
        """(labelled states, states the expert drove) that round ``round_index`` added, over every rank.

        Every method labels each state the expert drives, so the second count is the
        round's rows whose learner did not act.
        """
        shards = [s for s in self.shards() if s["round"] == round_index]
        self.verify(shards)
        expert = 0
        for shard in shards:
            meta = np.load(self.root / shard["files"]["meta"]["file"], mmap_mode="r", allow_pickle=False)
            expert += int((meta["learner_acted"] == 0).sum())
        return sum(s["rows"] for s in shards), expert

    def checksum(self) -> str:
        """One digest of the whole aggregate's content (for determinism checks)."""
        digest = hashlib.sha256()
        for shard in self.shards():
            for kind in ("frames", "meta"):
                digest.update(shard["files"][kind]["sha256"].encode())
        return digest.hexdigest()

"""Where every rollout's env seed comes from: disjoint ranges, defined here only.

- test / evaluation: seeds below ``VALIDATION_BASE`` (``evaluate --seed 1000`` uses
  1000, 1001, ...); no training or validation rollout ever uses them;
- validation: ``VALIDATION_BASE + i``, the same fixed episodes for every round and run;
- development: ``DEVELOPMENT_BASE`` to ``TRAIN_BASE``: tracks for comparing recipes and
  settings while tuning them (``evaluate --seed 900000``); a recipe is chosen on these,
  and its test-seed figure is measured once, after;
- training: ``TRAIN_BASE`` and up, one block per (run seed, round, rank); rank
  ``HUMAN_RANK``'s block holds the tracks a human drives (``drive``).

Test seeds are used for nothing but the final figures: no gain, recipe or
checkpoint is chosen on them.
"""

from __future__ import annotations

TEST_BASE = 1000  # evaluate's default first test seed
VALIDATION_BASE = 500_000
DEVELOPMENT_BASE = 900_000
TRAIN_BASE = 1_000_000
# Sizes of the training blocks: at most this many episodes per rank and round,
# ranks per round and rounds per run seed.
_EPISODES, _RANKS, _ROUNDS = 10_000, 100, 1_000
HUMAN_RANK = _RANKS - 1  # the block of `drive`'s tracks (a run never has 100 ranks)


def validation_seeds(count: int) -> list[int]:
    """The fixed validation episodes."""
    return [VALIDATION_BASE + i for i in range(count)]


def training_seeds(run_seed: int, round_index: int, rank: int, count: int) -> list[int]:
    """Seeds of ``count`` training episodes for one (run seed, round, rank)."""
    if not (0 <= count <= _EPISODES and 0 <= rank < _RANKS and 0 <= round_index < _ROUNDS and run_seed >= 0):
        raise ValueError(
            f"Seed block out of range: run seed {run_seed} (>= 0), round {round_index} (< {_ROUNDS}), "
            f"rank {rank} (< {_RANKS}), {count} episodes (<= {_EPISODES})."
        )
    block = ((run_seed * _ROUNDS + round_index) * _RANKS + rank) * _EPISODES
    return [TRAIN_BASE + block + i for i in range(count)]


def human_seeds(run_seed: int, round_index: int, count: int) -> list[int]:
    """Seeds of the tracks a human drives before round ``round_index`` of a run (``drive``)."""
    return training_seeds(run_seed, round_index, HUMAN_RANK, count)


def check_test_seed(seed: int, episodes: int) -> None:
    """Refuse evaluation seeds that overlap validation or training (test or development seeds only)."""
    last = seed + episodes - 1
    if not (0 <= seed and last < VALIDATION_BASE or DEVELOPMENT_BASE <= seed and last < TRAIN_BASE):
        raise ValueError(
            f"Evaluation seeds {seed}..{last} leave the test range [0, {VALIDATION_BASE}) and the development "
            f"range [{DEVELOPMENT_BASE}, {TRAIN_BASE}); validation and training use the seeds between and above."
        )

"""Average the weights of a run's kept rounds into one checkpoint that ``evaluate`` reads.

What ``--dagger.average_rounds K`` makes the run's policy, from a finished run's kept rounds
(``--dagger.keep_rounds``), with the same arithmetic (``models.ensemble.mean_state``): the
weights and batch-norm statistics averaged. The checkpoint's other entries (class,
hyperparameters) are the last round's.

    python docs/results/robust/average_rounds.py OUT.ckpt RUN/checkpoints/round4.ckpt round5.ckpt ...
"""

from __future__ import annotations

import argparse

import torch

from dagger_lightning.models.base import read_checkpoint
from dagger_lightning.models.ensemble import mean_state


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("output", help="the averaged checkpoint to write")
    parser.add_argument("rounds", nargs="+", help="round*.ckpt from --dagger.keep_rounds, of one run")
    args = parser.parse_args()
    checkpoints = [read_checkpoint(path, "cpu") for path in args.rounds]
    if len({c["policy_class"] for c in checkpoints}) != 1:
        raise SystemExit("average_rounds.py: the checkpoints hold different policy classes; give one run's rounds.")
    averaged = {**checkpoints[-1], "state_dict": mean_state([c["state_dict"] for c in checkpoints])}
    torch.save(averaged, args.output)
    print(f"{args.output}: the mean of {len(checkpoints)} rounds' weights")


if __name__ == "__main__":
    main()

"""Random-colour returns split by contrast: the tracks ``lowcontrast`` trains on, and the rest.

    python docs/results/robust/contrast.py robust-trunks3-half/0,1,2,3 lowcontrast-mix/0,1,2
    python docs/results/robust/contrast.py --file dev_best_random.json lowcontrast-mix/0,1,2
    python docs/results/robust/contrast.py --gap 40 --file dev_best_lowcontrast.json playfield/0,3

For each row (``NAME/SEEDS`` as ``ablations.py`` takes them), the episodes of each seed's
random-colour file (default ``eval_best_random.json``, test seeds from 1000) are split by
``palettes.is_low_contrast`` of their colours: a road within 60 of its background in every
channel, or 8 in luminance. The colours are not stored per episode, so they are drawn again
from each episode's seed as the env draws them; the ``colour_gap`` the file does store is
checked against the redrawn colours. Each side gives its episodes (over all seeds), the mean
return and the episodes under 800. ``--gap G`` splits by the stored ``colour_gap`` instead (the
road's largest channel difference from its background at most G: gymnasium's grass squares are
the background plus 20 in one channel), on a file of any palette.
"""

import argparse
import json

import numpy as np
from ablations import folders

from dagger_lightning.envs.car_racing import palette_generator
from dagger_lightning.envs.palettes import RANDOM, colour_gap, is_low_contrast, palette_colours


def low_contrast(seed: int, stored_gap: float) -> bool:
    """Whether the random-colour episode of env seed ``seed`` had a low-contrast road."""
    road, background, _ = palette_colours(RANDOM, palette_generator(seed))
    if abs(colour_gap(road, background) - stored_gap) > 0.06:  # the file rounds it to 0.1
        raise SystemExit(f"seed {seed}: redrawn colour gap {colour_gap(road, background):.1f} != stored {stored_gap}.")
    return is_low_contrast(road, background)


def side(returns: list[float]) -> str:
    if not returns:
        return "0 | — | —"
    return f"{len(returns)} | {np.mean(returns):.1f} | {sum(r < 800 for r in returns)}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", nargs="+", help="NAME/SEEDS, as ablations.py takes them")
    parser.add_argument("--file", default="eval_best_random.json", help="the random-colour file of each seed folder")
    parser.add_argument("--gap", type=float, help="split by the stored colour_gap <= GAP instead (any palette's file)")
    args = parser.parse_args()
    low_side = "low-contrast" if args.gap is None else f"colour gap <= {args.gap:g}"
    print(f"| run | {low_side} episodes | their mean | under 800 | other episodes | their mean | under 800 |")
    print("|---|---|---|---|---|---|---|")
    for row in args.rows:
        low, other = [], []
        for folder in folders(row):
            result = json.loads((folder / args.file).read_text())
            if args.gap is None and result["palette"] != "random":
                raise SystemExit(f"{folder / args.file} is on {result['palette']!r}; give a random-colour file.")
            for episode in result["episodes"]:
                if args.gap is None:
                    is_low = low_contrast(episode["seed"], episode["colour_gap"])
                else:
                    is_low = episode["colour_gap"] <= args.gap
                (low if is_low else other).append(episode["return"])
        print(f"| {row} | {side(low)} | {side(other)} |")


if __name__ == "__main__":
    main()

"""A run's rounds 4-6 as one policy, driven on the fit's own validation tracks, beside its validated rounds.

    python docs/results/robust/validate_rounds.py quickstart-val30 --seeds 23-30
    python docs/results/robust/validate_rounds.py quickstart-snapshot --seeds 31-35 --margins 2 10 20

The fit validates each round on the same 10 tracks (``seeds.validation_seeds``: 500000-500009, normal colours)
and keeps the best as best.ckpt. This drives the run's ``round4.ckpt round5.ckpt round6.ckpt`` as one (as
``evaluate --ckpt_path`` does, in the env workers) on those tracks, once per seed, into
``val10_rounds4-6_normal.json`` in the seed's folder (a file already there is read, not driven again). With
``--check`` it also drives best.ckpt there, against the score the fit logged for it (the float path of another
batch can move it). The table puts the validated rounds, the pick and its score beside E's, and per margin M which
policy a rule "E unless its validation mean is more than M below the pick's" would keep, with that policy's episodes
under 700 and laps on the 110 development tracks (``dev110.py``'s files).
"""

import argparse
import json
import os
from pathlib import Path

from dev110 import episodes, folder, seeds

ROUNDS = (4, 5, 6)
VALIDATION_TRACKS = 10


def drive(checkpoints: list[Path]) -> dict:
    """The policy's 10 validation episodes (normal colours), as the fit's validation drives them."""
    from dagger_lightning.dagger.methods import load_learner
    from dagger_lightning.dagger.rollout import default_num_envs, make_vector_env, rollout, summarise
    from dagger_lightning.models.ensemble import EnsemblePolicy
    from dagger_lightning.seeds import validation_seeds

    learners = [load_learner(path) for path in checkpoints]
    policy = learners[0] if len(learners) == 1 else EnsemblePolicy(learners)
    envs = make_vector_env(default_num_envs(None), "normal", 1000, render_observations=True, inference="workers")
    try:
        results = rollout(envs, validation_seeds(VALIDATION_TRACKS), policy=policy, beta=0.0, palette="normal")
    finally:
        envs.close()
    stats = summarise(results)
    return {
        "policy": " + ".join(map(str, checkpoints)),
        "seeds": validation_seeds(VALIDATION_TRACKS),
        "mean_return": stats["return_mean"],
        "min_return": stats["return_min"],
        "laps": sum(r.lap_finished for r in results),
        "returns": [r.episode_return for r in results],
    }


def validated(name: str, seed: int, runs: Path, check: bool) -> dict:
    out = folder(name, seed) / "val10_rounds4-6_normal.json"
    if not out.is_file():
        kept = runs / name / f"seed{seed}" / "checkpoints"
        result = drive([kept / f"round{i}.ckpt" for i in ROUNDS])
        if check:
            result["best_ckpt"] = drive([kept / "best.ckpt"])
        out.write_text(json.dumps(result, indent=1) + "\n")
    return json.loads(out.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("name", help="the run_recipe.sh variant whose runs kept their rounds")
    parser.add_argument("--seeds", type=seeds, required=True, help="a range, e.g. 31-35")
    parser.add_argument("--runs", type=Path, default=Path("runs/robust-recipes"), help="where the run folders are")
    parser.add_argument("--margins", type=float, nargs="+", default=[2.0, 10.0, 20.0])
    parser.add_argument("--check", action="store_true", help="also drive best.ckpt on the validation tracks")
    args = parser.parse_args()
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    print("| seed | validated rounds, pick | pick's score | E on the validation tracks (min, laps) | "
          + " | ".join(f"M = {m:g}: keeps" for m in args.margins) + " |")  # fmt: skip
    print("|---" * (4 + len(args.margins)) + "|")
    totals = {m: [0, 0, 0] for m in args.margins}
    for seed in args.seeds:
        history = json.loads((folder(args.name, seed) / "history.json").read_text())
        rounds = [r for r in history["rounds"] if "return_mean" in r]
        pick = int(rounds[-1]["selected_round"])
        picked = next(r["selection_score"] for r in rounds if r["round"] == pick)
        scores = " / ".join(f"{r['selection_score']:.1f}" for r in rounds)
        result = validated(args.name, seed, args.runs, args.check)
        cells = []
        for m in args.margins:
            arm = f"{args.name}:rounds4-6" if result["mean_return"] >= picked - m else args.name
            driven = episodes(arm, seed)
            if driven is None:  # its development tracks not driven yet
                cells.append(f"{'E' if ':' in arm else 'best'} (not driven)")
                continue
            under, laps = sum(e["return"] < 700 for e in driven), sum(e["lap_finished"] for e in driven)
            totals[m] = [totals[m][0] + under, totals[m][1] + laps, totals[m][2] + len(driven)]
            cells.append(f"{'E' if ':' in arm else 'best'} ({under}, {laps}/{len(driven)})")
        check = f"; best.ckpt here {result['best_ckpt']['mean_return']:.1f}" if "best_ckpt" in result else ""
        print(
            f"| {seed} | {scores}, r{pick} | {picked:.1f}{check} | {result['mean_return']:.1f} "
            f"({result['min_return']:.1f}, {result['laps']}/{VALIDATION_TRACKS}) | " + " | ".join(cells) + " |"
        )
    print("| all | | | | " + " | ".join(f"{u} under 700, {lap}/{n} laps" for u, lap, n in totals.values()) + " |")


if __name__ == "__main__":
    main()

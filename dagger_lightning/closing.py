"""The block ``make run`` ends with: how the run compares, and where its files are.

    python -m dagger_lightning.closing runs/quickstart --expected 900-930

Reads the run's ``evaluation.json`` (``evaluate --output``), evaluates the expert
on the same test seeds (no rendering: seconds), records a video of the policy it
evaluated (its ``checkpoints``: one, or several driven as one) on the first test
track, writes the run's report, and prints the result beside the expert's and the
expected range, the files' paths and the ``wandb sync`` command.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dagger_lightning.evaluation.evaluate import evaluate
from dagger_lightning.report import write_report
from dagger_lightning.runfolder import BEST_CHECKPOINT, CHECKPOINT_DIRNAME, EVALUATION_FILE, MEDIA_DIRNAME


def _expected(text: str) -> tuple[float, float]:
    low, _, high = text.partition("-")
    try:
        return float(low), float(high)
    except ValueError:
        raise ValueError(f"--expected {text!r} is not a range; write it as LOW-HIGH, e.g. 900-930.") from None


def closing_block(run: Path, expected: tuple[float, float] | None = None) -> tuple[str, dict[str, Path]]:
    """The block's text and the files it names (all of which exist when it returns)."""
    evaluation_path = run / EVALUATION_FILE
    if not evaluation_path.is_file():
        raise FileNotFoundError(f"{str(evaluation_path)!r} does not exist; run `evaluate ... --output` on the run.")
    result = json.loads(evaluation_path.read_text())
    seeds = [e["seed"] for e in result["episodes"]]
    # Test seeds are consecutive from the first (evaluate's contract).
    expert = evaluate(policy="expert", episodes=len(seeds), seed=seeds[0], palette=result["palette"], progress=False)
    # An evaluation.json written before it listed its checkpoints was of best.ckpt.
    policy = [Path(p) for p in result.get("checkpoints") or [run / CHECKPOINT_DIRNAME / BEST_CHECKPOINT]]
    media = run / MEDIA_DIRNAME
    evaluate(ckpt_path=policy, episodes=1, seed=seeds[0], palette=result["palette"], video_dir=str(media),
             num_envs=1, progress=False)  # fmt: skip
    if len(policy) == 1:
        files = {"policy": policy[0]}
    else:
        files = {f"policy, member {i} of {len(policy)}": path for i, path in enumerate(policy, 1)}
    files |= {
        "video (first test track)": media / f"{result['palette']}_seed{seeds[0]}.mp4",
        "report": write_report([run], run / "report"),
    }
    files.update({f"plot {p.stem}": p for p in sorted((run / "report").glob("*.png"))})
    wandb_runs = sorted((run / "wandb").glob("offline-run-*"))
    laps = sum(e["lap_finished"] for e in result["episodes"])
    lines = [
        "",
        "=" * 72,
        f"Learner {result['mean_return']:.1f} +- {result['std_return']:.1f} (min {result['min_return']:.1f}, "
        f"{laps}/{len(seeds)} laps) on test seeds {seeds[0]}-{seeds[-1]} ({result['palette']})",
        f"Expert  {expert['mean_return']:.1f} +- {expert['std_return']:.1f} (min {expert['min_return']:.1f}) "
        "on the same seeds",
    ]
    if expected is not None:
        inside = expected[0] <= result["mean_return"] <= expected[1]
        verdict = "typical" if inside else ("above the range" if result["mean_return"] > expected[1] else
                                            "below the range: a weak draw or a changed setup")  # fmt: skip
        lines.append(f"Expected (README) {expected[0]:.0f}-{expected[1]:.0f}: this run is {verdict}.")
    width = max(len(name) for name in files) + 1
    lines += ["", *[f"{name:<{width}} {path}" for name, path in files.items()]]
    if wandb_runs:
        lines += ["", f"{'upload the W&B run':<{width}} wandb sync {wandb_runs[-1]}"]
    lines.append("=" * 72)
    return "\n".join(lines), files


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dagger_lightning.closing",
        description="Compare a finished run with the expert and the expected range; list its files.",
    )
    parser.add_argument("run", type=Path, help="the run folder (with evaluation.json)")
    parser.add_argument("--expected", default=None, help="the README's expected range of the mean, LOW-HIGH")
    args = parser.parse_args(argv)
    try:
        text, _ = closing_block(args.run, _expected(args.expected) if args.expected else None)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``python -m dagger_lightning evaluate``: measure a policy on fixed test seeds.

Episode i uses env seed ``seed + i``. The same command evaluates the expert
(``--policy expert``; ``expert-pid`` is the plain PID variant), the quantised expert (``--policy expert-quantised``: the
expert's action mapped to a class and back, the ceiling of any classifier) and
any checkpoint (``--ckpt_path PATH``). The JSON follows the contract in docs/design.md;
``--palette all`` nests one such object per palette under ``"palettes"``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dagger_lightning.actions import MODES, STEERING_DECODES, ActionSet
from dagger_lightning.dagger.rollout import (
    FAILURE_STEPS,
    FAILURES,
    MISSED_TILES,
    default_num_envs,
    make_vector_env,
    rollout,
    summarise,
)
from dagger_lightning.envs import MAX_EPISODE_STEPS, PALETTE_NAMES, TEST_PALETTES, check_palette
from dagger_lightning.envs.palettes import AMBIGUOUS_GAP, LOW_CONTRAST
from dagger_lightning.experts import ExpertConfig
from dagger_lightning.runfolder import policy_checkpoints
from dagger_lightning.seeds import TEST_BASE, check_test_seed
from dagger_lightning.visuals import attention_figure, enlarge, frame_strip, write_video

POLICIES = ("expert", "expert-pid", "expert-quantised")


@dataclass
class QuantisedExpert:
    """The expert seen through an action set: what a perfect classifier would drive.

    The rollout passes the expert's labels; ``act`` is never asked for frames, so
    rollouts run with beta = 1 and quantise in ``transform``.
    """

    action_set: ActionSet

    def transform(self, actions: np.ndarray) -> np.ndarray:
        quantised = self.action_set.quantise(actions)
        if not self.action_set.predicts_pedals:
            quantised[:, 1:] = actions[:, 1:]  # the cruise control keeps the expert's pedals
        return quantised


def _attention_maps(learner, frames: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """The gates' coefficients of the network that drove each frame (a forward-training
    learner's segment network at that step)."""
    import torch

    if not hasattr(learner, "segments"):
        return learner.attention_maps(torch.from_numpy(frames)).numpy()
    which = np.minimum(steps // learner.segment_length, len(learner.segments) - 1)
    return np.concatenate(
        [learner.segments[k].attention_maps(torch.from_numpy(f[None])).numpy() for k, f in zip(which, frames)]
    )


def evaluate(
    *,
    policy: str | None = "expert",
    ckpt_path: str | Path | Sequence[str | Path] | None = None,
    palette: str = "normal",
    episodes: int = 20,
    seed: int = TEST_BASE,
    num_envs: int | None = None,
    max_episode_steps: int = MAX_EPISODE_STEPS,
    action_set: ActionSet | None = None,
    video_dir: str | None = None,
    attention_dir: str | None = None,
    progress: bool = True,
    env_cache: dict | None = None,
    steering_decode: str | None = None,
    test_draws: int = 0,
) -> dict[str, Any]:
    """Evaluate one policy on one palette; returns the contract's JSON object.

    Several ``ckpt_path`` entries drive as one ensemble (``models.ensemble``: the mean of
    their log-probabilities). ``num_envs`` None runs two envs per available core, in one
    env worker per core. With ``env_cache`` (a
    dict the caller closes), the env workers are kept there and reused by the next
    call (``--palette all``: every palette in the same workers, started once; an
    episode's palette is a reset argument, so the episodes are the same).
    ``steering_decode`` overrides the checkpoint's (``argmax``, ``expected`` or ``local``), so one
    set of weights can be measured both ways. ``test_draws`` K > 0 makes a checkpoint act on
    its mean log-probabilities over K random convolutions of each frame (for a learner
    trained with ``--model.augment [netrand]``); the draws come from torch's generator, so
    such episodes are not repeatable bit for bit.
    """
    check_palette(palette)
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {episodes}.")
    check_test_seed(seed, episodes)
    learner = None
    members = None  # how many checkpoints drive (None: a built-in policy)
    names = None  # their paths, in the order given
    transform = None
    expert = None
    if ckpt_path is not None:
        from dagger_lightning.dagger.methods import load_learner

        given = [ckpt_path] if isinstance(ckpt_path, (str, Path)) else list(ckpt_path)
        # A run's policy.json stands for the checkpoints it names (fit's choice of policy).
        paths = [p for g in given for p in (policy_checkpoints(g) if str(g).endswith(".json") else [g])]
        names = [str(Path(p)) for p in paths]
        twice = [name for i, name in enumerate(names) if name in names[:i]]
        if twice:
            raise ValueError(f"--ckpt_path names {twice[0]!r} twice; an ensemble takes each checkpoint once.")
        learners = [load_learner(p) for p in paths]
        # A forward-training run's learner acts through its frozen networks (segments).
        parts = [part for one in learners for part in getattr(one, "segments", [one])]
        name = " + ".join(map(str, paths))
        if steering_decode is not None:
            if steering_decode not in STEERING_DECODES:
                raise ValueError(
                    f"Unknown --steering_decode {steering_decode!r}; valid: {', '.join(STEERING_DECODES)}."
                )
            for part in parts:
                part.hparams.steering_decode = steering_decode
        steering_decode = parts[-1].hparams.get("steering_decode")
        if test_draws:
            from dagger_lightning.models.base import reads_steering_classes

            regressors = [part for part in parts if not reads_steering_classes(part)]
            if test_draws < 0 or regressors:
                raise ValueError(
                    f"--test_draws must be >= 0 and needs a classification policy's checkpoint (not PilotNet); "
                    f"got {test_draws} for {type((regressors or parts)[-1]).__name__}."
                )
            for part in parts:
                part.test_draws = test_draws
        learner, members = learners[0], len(learners)
        if members > 1:
            from dagger_lightning.models.ensemble import EnsemblePolicy

            if attention_dir:
                raise ValueError("--attention draws one network's gates; pass a single --ckpt_path, not an ensemble.")
            learner = EnsemblePolicy(learners)
    elif steering_decode is not None or test_draws:
        raise ValueError("--steering_decode and --test_draws apply to a learner's checkpoint; pass --ckpt_path PATH.")
    elif policy == "expert":
        name = "expert"
    elif policy == "expert-pid":
        name, expert = "expert-pid", ExpertConfig.plain_pid()
    elif policy == "expert-quantised":
        transform = QuantisedExpert(action_set or ActionSet()).transform
        name = "expert-quantised"
    else:
        raise ValueError(f"Unknown policy {policy!r}; valid policies: {', '.join(POLICIES)} (or --ckpt_path PATH).")
    if attention_dir and not hasattr(getattr(learner, "segments", [learner])[-1], "attention_maps"):
        raise ValueError(
            "--attention needs the checkpoint of an attention policy (AttentionPolicy, RecurrentAttentionPolicy)."
        )
    wants_pixels = learner is not None or video_dir is not None
    seeds = [seed + i for i in range(episodes)]
    # netrand's test-time draws come from torch's generator: in this process they come in one
    # order; spread over env workers they would follow which worker drove which episode.
    inference = "main" if test_draws else "workers"
    key = (default_num_envs(num_envs), max_episode_steps, wants_pixels, expert, inference)
    envs = None if env_cache is None else env_cache.get(key)
    if envs is None:
        envs = make_vector_env(key[0], palette, max_episode_steps, render_observations=wants_pixels, expert=expert,
                               inference=inference)  # fmt: skip
        if env_cache is not None:
            env_cache[key] = envs
    start = time.perf_counter()
    try:
        results = rollout(
            envs,
            seeds,
            policy=learner,
            beta=0.0 if learner is not None else 1.0,
            mix_seed=seed,
            palette=palette,
            video_episodes=episodes if (video_dir or attention_dir) else 0,
            progress=f"evaluate {name} on {palette}" if progress else None,
            expert_transform=transform,
        )
    finally:
        if env_cache is None:
            envs.close()
    elapsed = time.perf_counter() - start
    stats = summarise(results)
    if video_dir:
        for r in results:
            write_video(enlarge(r.video), Path(video_dir) / f"{palette}_seed{r.seed}.mp4")
            frame_strip(r.video, Path(video_dir) / f"{palette}_seed{r.seed}.png")
    if attention_dir:
        for r in results:
            picks = np.linspace(0, len(r.video) - 1, 6).astype(int)
            maps = _attention_maps(learner, r.video[picks], picks)
            attention_figure(
                r.video[picks],
                maps,
                Path(attention_dir) / f"{palette}_seed{r.seed}.png",
            )
    return {
        "policy": name,
        "palette": palette,
        "seed": seed,
        "episodes": [r.as_json() for r in results],
        "mean_return": stats["return_mean"],
        "std_return": stats["return_std"],
        "min_return": stats["return_min"],
        "lap_rate": stats["lap_rate"],
        "ambiguous": ambiguity(results),
        "failures": failures(results),
        "steps_per_second": stats["steps"] / max(elapsed, 1e-9),
        "steering_decode": steering_decode,
        "test_draws": test_draws,
        "members": members,
        "checkpoints": names,
    }


def ambiguity(results) -> dict[str, Any]:
    """How many episodes had a road nearly the colour of the background, and the return on the rest.

    Such episodes are counted, never dropped: ``mean_return`` is over all of them.
    """
    ambiguous, clear = _count_and_rest(results, lambda r: r.colour_gap < AMBIGUOUS_GAP)
    return {
        "gap_below": AMBIGUOUS_GAP,
        "episodes": ambiguous,
        "share": ambiguous / len(results),
        "mean_return_clear": clear,
    }


def failures(results) -> dict[str, Any]:
    """Per way of failing (``rollout.FAILURES``), how many episodes failed so and the return on the
    others: stalled (``FAILURE_STEPS`` steps or more, in all, more than ``STALL_STEPS`` after
    reaching a new tile), driven the wrong way for as long, and ended without a lap with at most
    ``MISSED_TILES`` tiles untouched (it went round, but cut past a tile). A car that turns round
    after a spin, or cuts across to a stretch it has passed, drives on over tiles it has visited:
    on one frame the road looks the same both ways and the same on every lap, so a policy that
    reads one frame cannot tell."""
    out: dict[str, Any] = {"steps_at_least": FAILURE_STEPS, "tiles_at_most": MISSED_TILES}
    for name, failed in FAILURES.items():
        out[name], out[f"mean_return_not_{name}"] = _count_and_rest(results, failed)
    return out


def _count_and_rest(results, picked) -> tuple[int, float | None]:
    """How many of the episodes ``picked`` picks, and the mean return of the others (None: no others)."""
    others = [r.episode_return for r in results if not picked(r)]
    return len(results) - len(others), float(np.mean(others)) if others else None


def summary_line(result: dict[str, Any]) -> str:
    n = len(result["episodes"])
    laps = sum(e["lap_finished"] for e in result["episodes"])
    line = (
        f"{result['policy']} on {result['palette']}: mean {result['mean_return']:.1f} "
        f"+- {result['std_return']:.1f}, min {result['min_return']:.1f}, laps {laps}/{n} "
        f"(seeds {result['seed']}-{result['seed'] + n - 1})"
    )
    return line + _ambiguity_note(result) + _failure_note(result)


def _ambiguity_note(result: dict[str, Any]) -> str:
    amb = result.get("ambiguous")
    if not amb or not amb["episodes"]:
        return ""
    rest = "n/a" if amb["mean_return_clear"] is None else f"{amb['mean_return_clear']:.1f}"
    return (
        f"; {amb['episodes']}/{len(result['episodes'])} episodes with road and background within "
        f"{amb['gap_below']:.0f} per channel, mean {rest} on the others"
    )


def _failure_note(result: dict[str, Any]) -> str:
    fail = result["failures"]
    if not any(fail[kind] for kind in FAILURES):
        return ""
    rest = fail["mean_return_not_stalled"]
    return (
        f"; {fail['stalled']}/{len(result['episodes'])} episodes stalled for {fail['steps_at_least']}+ steps "
        f"(mean {'n/a' if rest is None else f'{rest:.1f}'} on the others), {fail['wrong_way']} drove the wrong way "
        f"as long, {fail['missed_tiles']} went round short of a lap by {fail['tiles_at_most']} tiles or fewer"
    )


def markdown_table(results: dict[str, dict[str, Any]]) -> str:
    lines = ["| palette | mean | std | min | laps | ambiguous (mean on the others) "
             "| stalled, wrong way, missed tiles |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for palette, r in results.items():
        laps = sum(e["lap_finished"] for e in r["episodes"])
        n = len(r["episodes"])
        amb = r.get("ambiguous") or {"episodes": 0}
        other = f" ({amb['mean_return_clear']:.1f})" if amb["episodes"] and amb["mean_return_clear"] is not None else ""
        lines.append(
            f"| {palette} | {r['mean_return']:.1f} | {r['std_return']:.1f} | {r['min_return']:.1f} | {laps}/{n} "
            f"| {amb['episodes']}/{n}{other} | {_failures_cell(r, n)} |"
        )
    return "\n".join(lines)


def _failures_cell(result: dict[str, Any], n: int) -> str:
    return ", ".join(f"{result['failures'][kind]}/{n}" for kind in FAILURES)


def log_to_wandb(results: dict[str, dict[str, Any]], folder: str) -> str:
    """The per-palette results as a ``wandb.Table`` and the summary, in one W&B run; its folder."""
    import os

    import wandb

    Path(folder).mkdir(parents=True, exist_ok=True)
    first = next(iter(results.values()))
    config = {"policy": first["policy"], "seed": first["seed"], "episodes": len(first["episodes"])}
    run = wandb.init(project="dagger_lightning", job_type="evaluate", dir=folder, config=config,
                     mode=os.environ.get("WANDB_MODE", "offline"), name=f"evaluate {first['policy']}")  # fmt: skip
    columns = ["palette", "mean", "std", "min", "laps", "episodes", "ambiguous", *FAILURES]
    table = wandb.Table(columns=columns)
    for palette, r in results.items():
        laps = sum(e["lap_finished"] for e in r["episodes"])
        amb = (r.get("ambiguous") or {}).get("episodes", 0)
        table.add_data(palette, r["mean_return"], r["std_return"], r["min_return"], laps, len(r["episodes"]), amb,
                       *(r["failures"][kind] for kind in FAILURES))  # fmt: skip
        run.summary[f"evaluate/{palette}/mean_return"] = r["mean_return"]
    run.log({"evaluate/results": table})
    run.finish()
    wandb.teardown()  # waits for W&B's service to write the run out (finish alone may return first)
    return str(Path(run.dir).parent)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m dagger_lightning evaluate",
        description="Evaluate the expert or a checkpoint on CarRacing test seeds (episode i uses seed SEED+i).",
    )
    who = parser.add_mutually_exclusive_group()
    who.add_argument(
        "--policy",
        default=None,
        help=f"built-in policy: {', '.join(POLICIES)} (default: expert)",
    )
    who.add_argument(
        "--ckpt_path",
        default=None,
        nargs="+",
        metavar="PATH",
        help="a checkpoint written by `fit` (best.ckpt, last.ckpt); several drive as one ensemble, "
        "on the mean of their log-probabilities (PilotNets: of their actions): training seeds' best.ckpt, "
        "or a run's round*.ckpt from --dagger.keep_rounds; a run's checkpoints/policy.json stands for the "
        "checkpoints it names (the run's policy: best.ckpt, or its --dagger.snapshot_rounds)",
    )
    parser.add_argument(
        "--palette",
        default="normal",
        help=f"one of {', '.join(PALETTE_NAMES)}, or all (all but the training palette {LOW_CONTRAST})",
    )
    parser.add_argument("--episodes", type=int, default=20, help="episodes per palette (default 20)")
    parser.add_argument(
        "--seed",
        type=int,
        default=TEST_BASE,
        help=f"seed of the first episode (default {TEST_BASE})",
    )
    parser.add_argument(
        "--num_envs",
        type=int,
        default=None,
        help=f"parallel environments, in one worker process per core (default: two per available core, "
        f"here {default_num_envs(None)})",
    )
    parser.add_argument(
        "--max_episode_steps",
        type=int,
        default=MAX_EPISODE_STEPS,
        help="step cap per episode",
    )
    parser.add_argument(
        "--action_mode",
        default="factorised",
        help=f"expert-quantised only: {', '.join(MODES)}",
    )
    parser.add_argument(
        "--steering_buckets",
        type=int,
        default=11,
        help="expert-quantised only: steering classes",
    )
    parser.add_argument("--gas", type=float, nargs="+", default=[0.5], help="expert-quantised only: gas level(s)")
    parser.add_argument("--brake", type=float, nargs="+", default=[0.4], help="expert-quantised only: brake level(s)")
    parser.add_argument(
        "--steering_decode",
        default=None,
        choices=STEERING_DECODES,
        help="checkpoints only: read the steering head as its most likely bucket (argmax), its "
        "probability-weighted steering (expected), or that over the most likely bucket and its "
        "neighbours (local); default: what the checkpoint was trained with",
    )
    parser.add_argument(
        "--test_draws",
        type=int,
        default=0,
        metavar="K",
        help="checkpoints only: act on the mean over K random convolutions of each frame (netrand's "
        "test-time average, for a learner trained with --model.augment [netrand]); default 0: the frame itself",
    )
    parser.add_argument("--output", default=None, help="write the JSON result to this file")
    parser.add_argument(
        "--video", default=None, metavar="DIR", help="write an mp4 and a frame strip (png) per episode into DIR"
    )
    parser.add_argument(
        "--attention",
        default=None,
        metavar="DIR",
        help="attention checkpoints: overlays into DIR",
    )
    parser.add_argument("--no_progress", action="store_true", help="hide the progress bar")
    parser.add_argument(
        "--wandb",
        default=None,
        metavar="DIR",
        help="log the results as a W&B table into a run under DIR (offline unless WANDB_MODE says otherwise)",
    )
    return parser


def _check_output(path: str) -> Path:
    out = Path(path)
    if out.is_dir():
        raise ValueError(f"--output {path!r} is a folder; give a file name such as results.json.")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"--output {path!r} cannot be written: folder {str(parent)!r} does not exist.")
    return out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    env_cache: dict = {}  # every palette's episodes in the same env workers
    try:
        output = _check_output(args.output) if args.output else None
        palettes = list(TEST_PALETTES) if args.palette == "all" else [check_palette(args.palette)]
        action_set = ActionSet(
            mode=args.action_mode,
            steering_buckets=args.steering_buckets,
            gas=args.gas[0] if len(args.gas) == 1 else tuple(args.gas),
            brake=args.brake[0] if len(args.brake) == 1 else tuple(args.brake),
        )
        if args.ckpt_path is None and args.policy is None:
            args.policy = "expert"
        results = {}
        for palette in palettes:
            results[palette] = evaluate(
                policy=args.policy,
                ckpt_path=args.ckpt_path,
                palette=palette,
                episodes=args.episodes,
                seed=args.seed,
                num_envs=args.num_envs,
                max_episode_steps=args.max_episode_steps,
                action_set=action_set,
                video_dir=args.video,
                attention_dir=args.attention,
                progress=not args.no_progress,
                env_cache=env_cache,
                steering_decode=args.steering_decode,
                test_draws=args.test_draws,
            )
            print(summary_line(results[palette]), flush=True)
    except (ValueError, FileNotFoundError, RuntimeError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    finally:
        for envs in env_cache.values():
            envs.close()
    if len(palettes) > 1:
        print(markdown_table(results))
    if args.wandb:
        print(f"W&B run: {log_to_wandb(results, args.wandb)}")
    body = results[palettes[0]] if len(palettes) == 1 else {"palettes": results}
    if output is not None:
        tmp = output.with_name(f".{output.name}.tmp")
        tmp.write_text(json.dumps(body, indent=1))
        tmp.replace(output)
    return 0

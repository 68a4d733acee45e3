"""``python -m dagger_lightning report RUN_DIR... --output DIR``: the paper's tables and graphs.

Reads what ``fit`` leaves in each run folder (``history.json``: per-epoch loss
and accuracy, per-round validation return) and what ``evaluate --palette all``
wrote there (``evaluation.json``), and writes ``DIR/report.md`` with

- Table 1: validation loss and accuracy per architecture, with no regularisation,
  with weight decay and with dropout (final epoch);
- Table 2: loss and accuracy over DAgger rounds with weight decay (L2);
- Table 3: mean +- std return per architecture on every palette, with episode
  counts and seeds;
- where runs of the DAgger variants (``--dagger.method``) are among them, their
  label efficiency: test return against the expert labels spent;

and PNG graphs beside it: loss and accuracy vs epoch, return vs DAgger round,
DAgger vs behaviour cloning at equal labels, return per palette. A folder that
holds run folders (a sweep's output) stands for all of them. Where several runs
share an architecture and setting (seeds), cells are mean +- std over the runs.
A table whose runs are missing says so.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dagger_lightning.envs import TEST_PALETTES
from dagger_lightning.evaluation.intervals import (
    difference,
    interval,
    iqm,
    mean,
    performance_profile,
    probability_of_improvement,
)
from dagger_lightning.models import ARCHITECTURES
from dagger_lightning.runfolder import EVALUATION_FILE, HISTORY_FILE, HISTORY_VERSION

# Policy class name -> short name, in the paper's order (the order of ARCHITECTURES).
ARCHITECTURE_ORDER = {cls.__name__: short for short, cls in ARCHITECTURES.items()}
REGULARISATION_ORDER = ("none", "weight decay", "dropout", "weight decay + dropout")
# --dagger.method -> the name the tables print, in the order they list them (BC last).
METHOD_NAMES = {
    "dagger": "DAgger",
    "hg-dagger": "HG-DAgger",
    "ensemble-dagger": "EnsembleDAgger",
    "smile": "SMILe",
    "forward-training": "Forward training",
}
METHOD_ORDER = (*METHOD_NAMES.values(), "BC")


class ReportError(ValueError):
    """A run folder is missing or is not a dagger_lightning run."""


@dataclass
class RunData:
    """One finished (or partly finished) run, as the report reads it.

    Attributes:
        folder: the run folder.
        architecture: short architecture name (``feedforward``, ...).
        regularisation: ``none``, ``weight decay``, ``dropout`` or both.
        method: ``DAgger``, a variant (``HG-DAgger``, ``EnsembleDAgger``, ``SMILe``:
            ``--dagger.method``) or ``BC`` (beta = 1 in every round).
        history: the run's ``history.json``.
        evaluation: its ``evaluation.json`` (``--palette all``), if any.
    """

    folder: Path
    architecture: str
    regularisation: str
    method: str
    history: dict[str, Any]
    evaluation: dict[str, Any] | None

    @property
    def label(self) -> str:
        suffix = "" if self.method == "DAgger" else f", {self.method}"
        return f"{self.architecture} ({self.regularisation}{suffix})"


def _classify(history: dict[str, Any]) -> tuple[str, str, str]:
    architecture = ARCHITECTURE_ORDER.get(history["model"], history["model"])
    hparams = history.get("hparams", {})
    parts = []
    if hparams.get("weight_decay", 0.0) > 0:
        parts.append("weight decay")
    if hparams.get("dropout", 0.0) > 0:
        parts.append("dropout")
    dagger = history.get("dagger", {})
    bc = dagger.get("beta") == "constant" and dagger.get("beta_value") == 1.0
    method = "BC" if bc else METHOD_NAMES.get(dagger.get("method", "dagger"), dagger.get("method"))
    return architecture, " + ".join(parts) or "none", method


def load_run(folder: Path) -> RunData:
    """Read one run folder; ``ReportError`` if it is not one."""
    path = folder / HISTORY_FILE
    try:
        history = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ReportError(f"Run folder {str(folder)!r} has an unreadable {HISTORY_FILE} ({error}).") from error
    if history.get("version") != HISTORY_VERSION or "model" not in history:
        raise ReportError(f"{str(path)!r} is not a dagger_lightning history (version {HISTORY_VERSION}).")
    evaluation = None
    if (folder / EVALUATION_FILE).is_file():
        evaluation = json.loads((folder / EVALUATION_FILE).read_text())
    return RunData(folder, *_classify(history), history, evaluation)


def collect_runs(paths: list[Path]) -> list[RunData]:
    """The runs named by ``paths``: run folders, or folders holding run folders."""
    runs = []
    for path in paths:
        if not path.is_dir():
            raise ReportError(f"Run folder {str(path)!r} does not exist; pass folders written by `fit` or `sweep`.")
        if (path / HISTORY_FILE).is_file():
            runs.append(load_run(path))
            continue
        children = sorted(p for p in path.iterdir() if (p / HISTORY_FILE).is_file())
        if not children:
            raise ReportError(
                f"{str(path)!r} is not a dagger_lightning run folder (no {HISTORY_FILE} in it or its "
                "sub-folders); pass folders written by `fit` or `sweep`."
            )
        runs.extend(load_run(child) for child in children)
    return runs


# -- formatting ----------------------------------------------------------------------
SEED_SPREAD = ("Each cell over n runs (one per training seed): the mean ± the standard deviation, "
               "then the 95% interval of the mean from a bootstrap over the runs.")  # fmt: skip


def _finite(values: list[float | None]) -> list[float]:
    return [v for v in values if v is not None and np.isfinite(v)]


def _cell(values: list[float], percent: bool = False, digits: int = 3) -> str:
    values = _finite(values)
    if not values:
        return "—"
    scale, unit, digits = (100.0, "%", 1) if percent else (1.0, "", digits)
    mean = np.mean(values) * scale
    if len(values) == 1:
        return f"{mean:.{digits}f}{unit}"
    spread = interval([[v * scale] for v in values])  # one value per run: the bootstrap over the runs
    return (f"{mean:.{digits}f} ± {np.std(values) * scale:.{digits}f}{unit} "
            f"[{spread.low:.{digits}f}, {spread.high:.{digits}f}] (n={len(values)})")  # fmt: skip


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _architecture_rank(architecture: str) -> tuple[int, str]:
    """Sort key: the paper's order of architectures, unknown ones last."""
    order = list(ARCHITECTURE_ORDER.values())
    return (order.index(architecture) if architecture in order else len(order), architecture)


def _sorted_architectures(runs: list[RunData]) -> list[str]:
    return sorted({r.architecture for r in runs}, key=_architecture_rank)


def _final_epoch(run: RunData) -> dict[str, float]:
    epochs = run.history.get("epochs") or []
    return epochs[-1] if epochs else {}


# -- tables --------------------------------------------------------------------------
def table_1(runs: list[RunData]) -> list[str]:
    lines = ["## Table 1: loss and validation accuracy per architecture and regularisation", ""]
    dagger = [r for r in runs if r.method == "DAgger"]
    if not dagger:
        return [*lines, "_No DAgger runs found: Table 1 needs runs such as `sweep` makes._", ""]
    rows, missing, val_losses = [], [], {}
    for arch in _sorted_architectures(dagger):
        for g in REGULARISATION_ORDER:
            group = [_final_epoch(r) for r in dagger if r.architecture == arch and r.regularisation == g]
            val_losses[arch, g] = _finite([e.get("val_loss") for e in group])
            if not group:
                if g in REGULARISATION_ORDER[:3]:
                    missing.append(f"{arch} ({g})")
                    rows.append([arch, g, "—", "—", "—", "0"])
                continue
            rows.append([
                arch, g,
                _cell([e.get("train_loss") for e in group]),
                _cell(val_losses[arch, g]),
                _cell([e.get("val_acc_steer") for e in group], percent=True),
                str(len(group)),
            ])  # fmt: skip
    lines += _table(["architecture", "regularisation", "train loss", "val loss", "val acc (steer)", "runs"], rows)
    lines += ["", "Values of the final training epoch; validation is the held-out episodes of the aggregate. "
                  f"{SEED_SPREAD}"]  # fmt: skip
    if missing:
        lines += [f"Missing runs (shown as —): {', '.join(missing)}."]
    return [*lines, "", *_regularisation_effects(val_losses)]


def _regularisation_effects(val_losses: dict[tuple[str, str], list[float]]) -> list[str]:
    """Each regularisation's final validation loss against none, per architecture (``val_losses``
    by (architecture, regularisation), one per run), with its interval."""
    effects, significant = [], []
    for (arch, g), losses in val_losses.items():
        none = val_losses.get((arch, "none"), [])
        if g == "none" or len(losses) < 2 or len(none) < 2:
            continue
        d = difference([[v] for v in losses], [[v] for v in none])
        effects.append(f"{arch} {g} {d.value:+.3f} [{d.low:+.3f}, {d.high:+.3f}]")
        if d.excludes_zero:
            significant.append(f"{arch} {g} ({'lower' if d.high < 0 else 'higher'})")
    if not effects:
        return []
    verdict = (f"Significant: {', '.join(significant)}; every other difference is within the noise."
               if significant else "None of these differences is significant.")  # fmt: skip
    return [f"Validation loss against no regularisation (difference of means over the training seeds, 95% "
            f"interval from a bootstrap over the runs): {'; '.join(effects)}. {verdict}", ""]  # fmt: skip


def table_2(runs: list[RunData]) -> list[str]:
    lines = ["## Table 2: loss and accuracy over DAgger rounds with weight decay (L2)", ""]
    l2 = [r for r in runs if r.method == "DAgger" and r.regularisation == "weight decay"]
    if not l2:
        return [*lines, "_No DAgger runs with weight decay found: Table 2 needs them (`sweep` makes "
                        "`<architecture>-weight_decay`)._", ""]  # fmt: skip
    archs = _sorted_architectures(l2)
    rounds = max(len(r.history.get("rounds", [])) for r in l2)
    header = ["round"] + [f"{a}: {m}" for a in archs for m in ("val loss", "val acc", "return")]
    rows = []
    for i in range(rounds):
        row = [str(i)]
        for arch in archs:
            group = [r for r in l2 if r.architecture == arch]
            per_epoch = [[e for e in r.history.get("epochs", []) if int(e["round"]) == i] for r in group]
            last = [e[-1] for e in per_epoch if e]
            returns = [r.history["rounds"][i].get("return_mean") for r in group if len(r.history.get("rounds", [])) > i]
            row += [
                _cell([e.get("val_loss") for e in last]),
                _cell([e.get("val_acc_steer") for e in last], percent=True),
                _cell(returns, digits=1),
            ]
        rows.append(row)
    lines += _table(header, rows)
    lines += ["", "Loss and accuracy at the last epoch of each round (on the aggregate so far); return: mean "
                  f"validation return of the pure learner after the round. {SEED_SPREAD}"]  # fmt: skip
    return [*lines, ""]


def _evaluated_groups(runs: list[RunData]) -> tuple[list[str], dict[str, list[RunData]]]:
    """Evaluated runs pooled by setting (one run per training seed), in the paper's order."""
    groups: dict[str, list[RunData]] = defaultdict(list)
    for r in runs:
        if r.evaluation and "palettes" in r.evaluation:
            groups[r.label].append(r)
    labels = sorted(
        groups, key=lambda k: (groups[k][0].method != "DAgger", _architecture_rank(groups[k][0].architecture), k)
    )
    return labels, groups


def _returns_per_run(group: list[RunData], palette: str) -> list[list[float]]:
    """Each run's test returns on one palette (runs without that palette left out)."""
    out = []
    for r in group:
        result = r.evaluation["palettes"].get(palette)
        if result:
            out.append([e["return"] for e in result["episodes"]])
    return out


def _seed_list(group: list[RunData]) -> str:
    return ", ".join(str(r.history.get("dagger", {}).get("seed", "?")) for r in group)


def table_3(runs: list[RunData]) -> list[str]:
    lines = ["## Table 3: return per architecture on normal and re-coloured tracks", ""]
    labels, groups = _evaluated_groups(runs)
    if not labels:
        return [*lines, "_No evaluations found: Table 3 needs `evaluate --ckpt_path RUN/checkpoints/best.ckpt "
                        "--palette all --output RUN/evaluation.json` (`sweep` runs it)._", ""]  # fmt: skip
    rows = []
    for label in labels:
        row = [label, f"{len(groups[label])} ({_seed_list(groups[label])})"]
        for palette in TEST_PALETTES:
            per_run = _returns_per_run(groups[label], palette)
            if not per_run:
                row.append("—")
                continue
            tested = [r.evaluation["palettes"][palette] for r in groups[label] if r.evaluation["palettes"].get(palette)]
            laps = sum(e["lap_finished"] for result in tested for e in result["episodes"])
            episodes = sum(map(len, per_run))
            runs = "" if len(per_run) == len(groups[label]) else f", {len(per_run)} of {len(groups[label])} runs"
            row.append(f"{interval(per_run, mean)} · IQM {interval(per_run, iqm)} ({episodes} ep{runs}, {laps} laps)")
        rows.append(row)
    lines += _table(["policy (best checkpoint)", "runs (training seeds)"] + list(TEST_PALETTES), rows)
    seeds = sorted({e["seed"] for r in groups[labels[0]] for x in r.evaluation["palettes"].values()
                    for e in x["episodes"]})  # fmt: skip
    lines += [
        "",
        f"Each cell: the mean return [95% CI] and the interquartile mean [95% CI], pooled over the runs (one per "
        f"training seed) and their test episodes (env seeds {seeds[0]}-{seeds[-1]}, the same tracks on every "
        "palette); the intervals come from a two-level bootstrap (runs, then episodes; "
        "`dagger_lightning/evaluation/intervals.py`), then episodes and laps completed. `random` is domain "
        "randomisation of all colours; `color` and `color3` are CarRacingExtension's colour shifts.",
        "",
    ]
    return lines + _missing_seeds(labels, groups) + _significance(labels, groups)


def _missing_seeds(labels: list[str], groups: dict[str, list[RunData]]) -> list[str]:
    """Settings evaluated for fewer training seeds than the others, named with the seeds they lack."""
    seeds = lambda group: {r.history.get("dagger", {}).get("seed") for r in group}  # noqa: E731
    every = set().union(*(seeds(groups[k]) for k in labels))
    missing = [f"{k}: seed {', '.join(str(s) for s in sorted(every - seeds(groups[k])))}"
               for k in labels if seeds(groups[k]) != every]  # fmt: skip
    return [f"Missing seeds: {'; '.join(missing)}.", ""] if missing else []


def _significance(labels: list[str], groups: dict[str, list[RunData]]) -> list[str]:
    """Each DAgger setting against the feed-forward CNN of the same regularisation, per palette, in words."""
    baseline = {groups[k][0].regularisation: k for k in labels
                if groups[k][0].architecture == "feedforward" and groups[k][0].method == "DAgger"}  # fmt: skip
    lines = ["### Against the feed-forward CNN", ""]
    rows, words = [], []
    for label in labels:
        first = groups[label][0]
        ref = baseline.get(first.regularisation)
        if ref is None or ref == label:
            continue
        row = [f"{label} vs {ref}"]
        for palette in TEST_PALETTES:
            x, y = _returns_per_run(groups[label], palette), _returns_per_run(groups[ref], palette)
            if not x or not y:
                row.append("—")
                continue
            diff = difference(x, y)
            poi = probability_of_improvement(np.concatenate(x), np.concatenate(y))
            row.append(f"{diff.value:+.1f} [{diff.low:+.1f}, {diff.high:+.1f}], P(X>Y) {poi:.2f}")
            if diff.excludes_zero:
                words.append(f"{label} {'beats' if diff.value > 0 else 'trails'} {ref} on {palette} "
                             f"({diff.value:+.1f}, CI {diff.low:+.1f} to {diff.high:+.1f})")  # fmt: skip
        rows.append(row)
    if not rows:
        return []
    lines += _table(["comparison"] + list(TEST_PALETTES), rows)
    lines += ["", "Each cell: the difference of mean returns [95% CI] and the probability that an episode of the "
              "first beats one of the second. A difference is significant where its interval excludes 0."]  # fmt: skip
    if words:
        lines += ["", "Significant: " + "; ".join(words) + ". Every other difference is within the noise."]
    else:
        lines += ["", "No difference is significant: every interval includes 0."]
    return [*lines, ""]


# -- graphs --------------------------------------------------------------------------
def labels_of(run: RunData) -> int:
    """The expert labels the whole run collected (older runs without counts: the aggregate's size)."""
    counts = run.history.get("labels")
    if counts:
        return int(sum(c["labels"] for c in counts))
    rounds = run.history.get("rounds", [])
    return int(rounds[-1].get("dataset_size", 0)) if rounds else 0


def best_checkpoint_record(run: RunData) -> dict | None:
    """The history record of the round best.ckpt holds (``selected_round``; in histories
    from before it, the first round with the best validation score), or None without rounds."""
    rounds = run.history.get("rounds", [])
    if not rounds:
        return None
    if "selected_round" in rounds[-1]:
        return next(h for h in rounds if int(h["round"]) == int(rounds[-1]["selected_round"]))
    scores = [h.get("selection_score", h.get("return_mean", -np.inf)) for h in rounds]
    return rounds[int(np.argmax(scores))]  # the first of equal scores: a tie does not replace best.ckpt


def best_checkpoint_labels(run: RunData) -> int:
    """The labels best.ckpt trained on: those of the round it holds."""
    best = best_checkpoint_record(run)
    return 0 if best is None else int(best.get("labels_total", best.get("dataset_size", 0)))


def _was_validated(record: dict) -> bool:
    """Whether a round's history record has a validation return (rounds before --dagger.validate_from have none)."""
    return "return_mean" in record


def _validated(run: RunData) -> list[dict]:
    """The run's history records of the rounds it validated."""
    return [h for h in run.history.get("rounds", []) if _was_validated(h)]


def _normal_episodes(run: RunData) -> list[dict] | None:
    """The run's test episodes on the normal palette (``evaluate --palette all`` or ``--palette normal``)."""
    evaluation = run.evaluation or {}
    if "palettes" in evaluation:
        return (evaluation["palettes"].get("normal") or {}).get("episodes")
    return evaluation.get("episodes") if evaluation.get("palette") == "normal" else None


def _method_rank(run: RunData) -> tuple[int, str]:
    return (METHOD_ORDER.index(run.method) if run.method in METHOD_ORDER else len(METHOD_ORDER), run.method)


def label_efficiency(runs: list[RunData]) -> list[str]:
    lines = ["## Label efficiency: test return against the expert labels spent", ""]
    episodes_of = {r.folder: _normal_episodes(r) for r in runs}
    evaluated = sorted(((r, episodes_of[r.folder]) for r in runs if episodes_of[r.folder]),
                       key=lambda x: (_method_rank(x[0]), labels_of(x[0])))  # fmt: skip
    if not evaluated:
        return [*lines, "_No evaluations on the normal palette found._", ""]
    rows = []
    for r, episodes in evaluated:
        returns = np.array([e["return"] for e in episodes])
        expert = sum(c["expert_steps"] for c in r.history.get("labels", [])) or None
        rows.append([
            r.method, r.architecture, r.folder.name, f"{best_checkpoint_labels(r):,}", f"{labels_of(r):,}",
            f"{expert:,}" if expert is not None else "—", str(len(r.history.get("rounds", []))),
            f"{returns.mean():.1f} ± {returns.std():.1f}", f"{returns.min():.1f}",
            f"{sum(e['lap_finished'] for e in episodes)}/{len(episodes)}",
        ])  # fmt: skip
    seeds = sorted({e["seed"] for _, episodes in evaluated for e in episodes})
    header = ["method", "architecture", "run", "labels (best checkpoint)", "labels (run)", "expert-driven steps",
              "rounds", "test return (mean ± std)", "min", "laps"]  # fmt: skip
    lines += _table(header, rows)
    lines += [
        "",
        f"Best checkpoint of each run on the normal palette, test seeds {seeds[0]}-{seeds[-1]}. Labels: the "
        "states the expert labelled into the aggregate (gated methods label only the states they query), up "
        "to the round best.ckpt was saved after, and over the whole run; expert-driven: the steps the "
        "expert's action was executed, over the whole run. The graph "
        "`label_efficiency.png` gives each run's validation return after every round against the labels so far.",
        "",
    ]
    return lines


def _plots(runs: list[RunData], output: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    written = []
    dagger = [r for r in runs if r.method == "DAgger"]
    plain = [r for r in dagger if r.regularisation == "none"] or dagger

    fig, (ax_loss, ax_acc) = plt.subplots(1, 2, figsize=(11, 4))
    for r in plain:
        epochs = r.history.get("epochs", [])
        x = [e["epoch"] + 1 for e in epochs]
        (line,) = ax_loss.plot(x, [e.get("val_loss", np.nan) for e in epochs], label=f"{r.label} val")
        ax_loss.plot(x, [e.get("train_loss", np.nan) for e in epochs], "--", color=line.get_color(), alpha=0.6)
        ax_acc.plot(x, [100 * e.get("val_acc_steer", np.nan) for e in epochs], label=r.label)
    per_round = {r.history.get("dagger", {}).get("epochs_per_round") for r in plain}
    if len(per_round) == 1 and None not in per_round:  # a new DAgger round (more data) starts after these epochs
        longest = max(len(r.history.get("epochs", [])) for r in plain)
        for ax in (ax_loss, ax_acc):
            step = next(iter(per_round))
            for x in range(step, longest, step):
                ax.axvline(x + 0.5, color="grey", lw=0.6, ls=":")
    ax_loss.set(xlabel="epoch", ylabel="loss (solid: val, dashed: train)", title="Loss vs epoch")
    ax_acc.set(xlabel="epoch", ylabel="validation accuracy, steering (%)", title="Validation accuracy vs epoch")
    for ax in (ax_loss, ax_acc):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    written.append(_save(fig, output / "loss_accuracy_vs_epoch.png"))

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for r in plain + [r for r in runs if r.method == "BC"]:
        rounds = _validated(r)
        x = [h["round"] for h in rounds]
        mean = np.array([h["return_mean"] for h in rounds])
        std = np.array([h["return_std"] for h in rounds])
        ax.errorbar(x, mean, yerr=std, capsize=3, marker="o", label=r.label)
    ax.set(xlabel="DAgger round", ylabel="validation return (mean ± std)", title="Return vs DAgger round")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    written.append(_save(fig, output / "return_vs_round.png"))

    pairs = [
        (a, [r for r in runs if r.architecture == a and r.regularisation == "none"])
        for a in _sorted_architectures(runs)
    ]
    pairs = [(a, group) for a, group in pairs if {r.method for r in group} >= {"DAgger", "BC"}]
    if pairs:
        fig, ax = plt.subplots(figsize=(6.5, 4))
        tested = all(len(_test_returns(r)) == len(_validated(r)) > 0 for _, group in pairs for r in group)
        for arch, group in pairs:
            for method in ("DAgger", "BC"):
                runs_of = [r for r in group if r.method == method]
                x, y, low, high = _labels_curve(runs_of, tested)
                (line,) = ax.plot(x, y, marker="o" if method == "DAgger" else "s",
                                  label=f"{arch} {method} ({len(runs_of)} run{'s' * (len(runs_of) > 1)})")  # fmt: skip
                ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2)
        kind = "test return (mean, 95% CI over runs and episodes)" if tested else "validation return (mean, 95% CI)"
        ax.set(xlabel="expert labels (states in the aggregate)", ylabel=kind,
               title="DAgger vs behaviour cloning at equal labels")  # fmt: skip
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        written.append(_save(fig, output / "dagger_vs_bc.png"))

    if any(r.method not in ("DAgger", "BC") for r in runs):
        written.append(_label_efficiency_plot(runs, output, plt))

    evaluated = [r for r in runs if r.evaluation and "palettes" in r.evaluation]
    if evaluated:
        fig, ax = plt.subplots(figsize=(8, 4))
        width = 0.8 / len(evaluated)
        for i, r in enumerate(evaluated):
            stats = [r.evaluation["palettes"].get(p) for p in TEST_PALETTES]
            means = [s["mean_return"] if s else np.nan for s in stats]
            stds = [s["std_return"] if s else 0.0 for s in stats]
            ax.bar(np.arange(len(TEST_PALETTES)) + i * width, means, width, yerr=stds, capsize=2, label=r.label)
        ax.set_xticks(np.arange(len(TEST_PALETTES)) + 0.4 - width / 2, TEST_PALETTES)
        ax.set(ylabel="test return (mean ± std)", title="Return per palette (best checkpoints)")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
        written.append(_save(fig, output / "return_per_palette.png"))
        written.append(_profiles(runs, output, plt))
    return written


def _test_returns(run: RunData) -> dict[int, list[float]]:
    """The run's test returns after each round (``--dagger.test_episodes``), by round."""
    return {t["round"]: t["returns"] for t in run.history.get("test_returns", [])}


def _labels_curve(runs: list[RunData], tested: bool):
    """Per round, over the runs: mean labels, and the mean return with its two-level bootstrap
    interval (test returns where every run has them, else the validation means, one per run)."""
    depth = min(len(r.history.get("rounds", [])) for r in runs)
    x, y, low, high = [], [], [], []
    for i in range(depth):
        records = [r.history["rounds"][i] for r in runs]
        if not all(map(_was_validated, records)):
            continue
        x.append(np.mean([h.get("labels_total", h.get("dataset_size", i)) for h in records]))
        per_run = [_test_returns(r)[i] for r in runs] if tested else [[h["return_mean"]] for h in records]
        ci = interval(per_run, mean)
        y.append(ci.value)
        low.append(ci.low)
        high.append(ci.high)
    return x, y, low, high


def _label_efficiency_plot(runs: list[RunData], output: Path, plt) -> Path:
    """Validation return after every round against the labels the policy trained on, one line per run;
    the best checkpoint's test return (mean ± std) as a star at the labels it trained on."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in sorted(runs, key=lambda r: (_method_rank(r), r.folder.name)):
        rounds = _validated(r)
        x = [h.get("labels_total", h.get("dataset_size", np.nan)) for h in rounds]
        (line,) = ax.plot(x, [h["return_mean"] for h in rounds], marker="o", label=f"{r.method} ({r.folder.name})")
        episodes = _normal_episodes(r)
        if episodes:
            returns = [e["return"] for e in episodes]
            ax.errorbar([best_checkpoint_labels(r)], [np.mean(returns)], yerr=[np.std(returns)], marker="*", ms=12,
                        capsize=3,
                        color=line.get_color())  # fmt: skip
    ax.set(xlabel="expert labels", ylabel="return (lines: validation; stars: test)",
           title="Label efficiency of the DAgger variants")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return _save(fig, output / "label_efficiency.png")


def _profiles(runs: list[RunData], output: Path, plt) -> Path:
    """Performance profiles: the share of test episodes above each return, one panel per palette."""
    labels, groups = _evaluated_groups(runs)
    thresholds = np.linspace(-100, 1000, 221)
    fig, axes = plt.subplots(1, len(TEST_PALETTES), figsize=(3 * len(TEST_PALETTES), 3), sharey=True)
    for ax, palette in zip(axes, TEST_PALETTES):
        for label in labels:
            per_run = _returns_per_run(groups[label], palette)
            if per_run:
                ax.plot(thresholds, performance_profile(np.concatenate(per_run), thresholds), label=label)
        ax.set(title=palette, xlabel="return τ")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of episodes with return > τ")
    axes[-1].legend(fontsize=6)
    return _save(fig, output / "performance_profiles.png")


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def _runs_section(runs: list[RunData]) -> list[str]:
    rows = []
    for r in runs:
        d = r.history.get("dagger", {})
        t = r.history.get("timings", {})
        rows.append([
            r.folder.name, r.architecture, r.regularisation, r.method,
            f"{len(r.history.get('rounds', []))}/{d.get('rounds', '?')}", str(len(r.history.get("epochs", []))),
            str(d.get("episodes_per_round", "?")), str(d.get("seed", "?")),
            f"{t.get('rollout_s', 0):.0f} / {t.get('validation_s', 0):.0f}",
            "yes" if r.evaluation else "no",
        ])  # fmt: skip
    header = ["run", "architecture", "regularisation", "method", "rounds", "epochs", "episodes/round", "seed",
              "rollout / validation s", "evaluated"]  # fmt: skip
    return ["## Runs", "", *_table(header, rows), ""]


def write_report(folders: list[Path], output: Path) -> Path:
    """Write ``output/report.md`` and its PNGs from the runs in ``folders``; returns the report's path."""
    runs = collect_runs([Path(f) for f in folders])
    output.mkdir(parents=True, exist_ok=True)
    plots = _plots(runs, output)
    lines = ["# dagger_lightning report", "", f"{len(runs)} runs.", ""]
    lines += table_1(runs) + table_2(runs) + table_3(runs)
    if any(r.method not in ("DAgger", "BC") for r in runs):
        lines += label_efficiency(runs)
    lines += ["## Graphs", ""] + [f"![{p.stem}]({p.name})" for p in plots] + [""]
    lines += _runs_section(runs)
    path = output / "report.md"
    path.write_text("\n".join(lines))
    return path


def markdown_tables(text: str) -> dict[str, tuple[list[str], list[list[str]]]]:
    """The tables of a report: {the heading above each: (columns, rows)}, cells as written.

    A second table under one heading is named with " (2)", and so on."""
    tables: dict[str, tuple[list[str], list[list[str]]]] = {}
    heading, lines = "report", text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("## ") or line.startswith("### "):
            heading = line.lstrip("#").split(":")[0].strip()
        is_header = line.startswith("|") and i + 1 < len(lines) and lines[i + 1].startswith("|---")
        if is_header:
            name, k = heading, 1
            while name in tables:
                k += 1
                name = f"{heading} ({k})"
            cells = [[c.strip() for c in row.strip().strip("|").split("|")] for row in lines[i:]]
            rows = []
            for row, raw in zip(cells[2:], lines[i + 2 :]):
                if not raw.startswith("|"):
                    break
                rows.append(row)
            tables[name] = (cells[0], rows)
    return tables


def log_to_wandb(output: Path, folder: str) -> str:
    """The report's tables (``wandb.Table``), graphs (``wandb.Image``) and files (a "report"
    artefact) in one W&B run under ``folder`` (offline unless WANDB_MODE says otherwise); its folder."""
    import os

    import wandb

    Path(folder).mkdir(parents=True, exist_ok=True)
    run = wandb.init(project="dagger_lightning", job_type="report", dir=folder, name="report",
                     mode=os.environ.get("WANDB_MODE", "offline"))  # fmt: skip
    for name, (columns, rows) in markdown_tables((output / "report.md").read_text()).items():
        run.log({f"report/{name}": wandb.Table(columns=columns, data=rows)})
    for png in sorted(output.glob("*.png")):
        run.log({f"report/{png.stem}": wandb.Image(str(png))})
    artifact = wandb.Artifact("report", type="report", description="report.md and its graphs")
    artifact.add_dir(str(output))
    run.log_artifact(artifact)
    run.finish()
    wandb.teardown()  # waits for W&B's service to write the run out (finish alone may return first)
    return str(Path(run.dir).parent)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dagger_lightning report",
        description="Tables 1-3 and graphs (report.md + PNGs) from finished runs.",
    )
    parser.add_argument("runs", nargs="+", type=Path, help="run folders, or folders that hold run folders")
    parser.add_argument("--output", required=True, type=Path, help="folder for report.md and the PNGs")
    parser.add_argument(
        "--wandb",
        metavar="FOLDER",
        default=None,
        help="also log the tables, graphs and files to a W&B run in FOLDER (offline unless WANDB_MODE=online)",
    )
    args = parser.parse_args(argv)
    try:
        if args.output.exists() and not args.output.is_dir():
            raise ReportError(f"--output {str(args.output)!r} is a file; pass a folder.")
        path = write_report(args.runs, args.output)
    except (ReportError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(path.read_text())
    print(f"Wrote {path}", file=sys.stderr)
    if args.wandb:
        print(f"W&B run: {log_to_wandb(args.output, args.wandb)}", file=sys.stderr)
    return 0

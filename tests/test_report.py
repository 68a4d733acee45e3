"""`sweep` and `report` from small real runs: every table and graph, missing runs, bad folders."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dagger_lightning.envs import PALETTE_NAMES
from dagger_lightning.report import main as report_main

TINY = ["--dagger.rounds", "2", "--dagger.epochs_per_round", "1", "--dagger.episodes_per_round", "2",
        "--dagger.max_episode_steps", "80", "--dagger.validation_episodes", "1", "--dagger.num_envs", "1",
        "--data.val_every", "2"]  # fmt: skip


def sweep(output, *extra):
    cmd = [sys.executable, "-m", "dagger_lightning", "sweep", "--quick", "--architectures", "feedforward",
           "--episodes", "1", "--max_episode_steps", "60", "--output", str(output), *TINY, *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    output = tmp_path_factory.mktemp("sweep")
    done = sweep(output)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    return output, done


def test_sweep_runs_every_setting_and_reports_every_table_and_graph(swept):
    output, done = swept
    assert sorted(p.name for p in output.iterdir() if (p / "history.json").is_file()) == [
        "feedforward-dropout", "feedforward-none", "feedforward-none-bc", "feedforward-weight_decay"]  # fmt: skip
    report = (output / "report" / "report.md").read_text()
    for heading in ("## Table 1", "## Table 2", "## Table 3"):
        assert heading in report
    assert "_No" not in report  # no table is missing its runs
    table_1 = report.split("## Table 1")[1].split("## Table 2")[0]
    for regularisation in ("none", "weight decay", "dropout"):
        assert f"| feedforward | {regularisation} | " in table_1
    assert "| — |" not in table_1
    table_2 = report.split("## Table 2")[1].split("## Table 3")[0]
    assert "| 0 |" in table_2 and "| 1 |" in table_2  # one row per DAgger round
    table_3 = report.split("## Table 3")[1].split("## Graphs")[0]
    assert "feedforward (none)" in table_3 and "feedforward (none, BC)" in table_3
    assert "normal | green | purple | blue | random" in table_3 and "(1 ep," in table_3
    for png in ("loss_accuracy_vs_epoch", "return_vs_round", "dagger_vs_bc", "return_per_palette"):
        assert (output / "report" / f"{png}.png").stat().st_size > 5000, png
        assert f"({png}.png)" in report
    evaluation = json.loads((output / "feedforward-none" / "evaluation.json").read_text())
    assert list(evaluation["palettes"]) == ["normal", "green", "purple", "blue", "random", "color", "color3"]
    assert (output / "report" / "performance_profiles.png").stat().st_size > 5000
    assert "Sweep wall time so far" in done.stdout and (output / "wall_time.json").is_file()


def test_sweep_again_skips_what_is_finished(swept):
    output, _ = swept
    done = sweep(output)
    assert done.returncode == 0, done.stderr[-2000:]
    assert ": fit" not in done.stdout and ": evaluate" not in done.stdout


def test_missing_runs_are_named_instead_of_failing(swept, tmp_path, capsys):
    output, _ = swept
    assert report_main([str(output / "feedforward-none"), "--output", str(tmp_path)]) == 0
    report = (tmp_path / "report.md").read_text()
    assert "No DAgger runs with weight decay found" in report
    assert "Missing runs (shown as —): feedforward (weight decay), feedforward (dropout)" in report


@pytest.mark.parametrize("make, message", [
    (lambda p: p / "nowhere", "does not exist"),
    (lambda p: (p / "photos").mkdir() or p / "photos", "is not a dagger_lightning run folder"),
])  # fmt: skip
def test_missing_or_foreign_folder_is_one_sentence(tmp_path, make, message):
    folder = make(tmp_path)
    done = subprocess.run([sys.executable, "-m", "dagger_lightning", "report", str(folder), "--output",
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 2
    assert message in done.stderr and done.stderr.count("\n") == 1, done.stderr


def test_output_that_is_a_file_is_refused(swept, tmp_path, capsys):
    output, _ = swept
    target = tmp_path / "report.md"
    target.write_text("keep me")
    assert report_main([str(output), "--output", str(target)]) == 2
    assert "is a file; pass a folder" in capsys.readouterr().err
    assert target.read_text() == "keep me"


def test_report_to_wandb_logs_each_table_graph_and_the_files(swept, tmp_path):
    from dagger_lightning.report import markdown_tables

    output, _ = swept
    assert report_main([str(output), "--output", str(tmp_path / "report"), "--wandb", str(tmp_path / "wb")]) == 0
    tables = markdown_tables((tmp_path / "report" / "report.md").read_text())
    assert {"Table 1", "Table 2", "Table 3", "Runs"} <= set(tables)
    columns, rows = tables["Table 1"]
    assert columns[:2] == ["architecture", "regularisation"] and len(rows) == 3
    assert all(len(row) == len(columns) for row in rows)
    (blob,) = (tmp_path / "wb").glob("wandb/offline-run-*/run-*.wandb")
    data = blob.read_bytes()
    for key in ("report/Table 1", "report/Table 3", "report/return_vs_round", "report.md"):
        assert key.encode() in data, key
    pngs = sorted(p.name for p in (tmp_path / "report").glob("*.png"))
    staged = [p.name for p in (tmp_path / "wb").glob("wandb/offline-run-*/files/media/images/report/*.png")]
    assert len(staged) == len(pngs) > 3


def test_runs_of_several_seeds_become_mean_std_and_interval():
    from dagger_lightning.report import _cell

    # Two runs: a bootstrap mean is 1, 2 or 3 (a quarter of the draws each end), so 1 and 3 bound it.
    assert _cell([1.0, 3.0]) == "2.000 ± 1.000 [1.000, 3.000] (n=2)"
    assert _cell([0.25, 0.75], percent=True) == "50.0 ± 25.0% [25.0, 75.0] (n=2)"
    assert _cell([0.5], percent=True) == "50.0%"
    assert _cell([None, float("nan")]) == "—"


def test_regularisation_is_compared_with_none_over_the_seeds():
    from dagger_lightning.report import RunData, table_1

    def run(regularisation, val_loss):
        history = {"epochs": [{"round": 0, "train_loss": 0.5, "val_loss": val_loss, "val_acc_steer": 0.5}]}
        return RunData(Path("x"), "feedforward", regularisation, "DAgger", history, None)

    runs = [run("none", v) for v in (2.0, 2.2)] + [run("dropout", v) for v in (1.0, 1.2)]
    runs += [run("weight decay", v) for v in (1.8, 2.4)]
    text = "\n".join(table_1(runs))
    # Dropout's seeds both lie 1.0 below none's: every bootstrap draw of the difference is -1.2 to -0.8.
    assert "feedforward dropout -1.000 [-1.200, -0.800]" in text
    assert "feedforward weight decay +0.000 [" in text
    assert "Significant: feedforward dropout (lower); every other difference is within the noise." in text


def _seed_copy(source, target, seed, score):
    """A copy of a run folder as if trained with another seed, every test return set to ``score``."""
    shutil.copytree(source, target, ignore=shutil.ignore_patterns("wandb", "data", "checkpoints"))
    history = json.loads((target / "history.json").read_text())
    history["dagger"]["seed"] = seed
    (target / "history.json").write_text(json.dumps(history))
    if (target / "evaluation.json").is_file():
        evaluation = json.loads((target / "evaluation.json").read_text())
        for result in evaluation["palettes"].values():
            for episode in result["episodes"]:
                episode["return"] = score
        (target / "evaluation.json").write_text(json.dumps(evaluation))


def test_report_pools_seeds_with_intervals_and_names_a_missing_seed(swept, tmp_path):
    output, _ = swept
    _seed_copy(output / "feedforward-none", tmp_path / "seed0" / "feedforward-none", 0, 900.0)
    _seed_copy(output / "feedforward-none", tmp_path / "seed1" / "feedforward-none", 1, 500.0)
    _seed_copy(output / "feedforward-none-bc", tmp_path / "seed0" / "feedforward-none-bc", 0, 300.0)
    assert report_main([str(tmp_path / "seed0"), str(tmp_path / "seed1"), "--output", str(tmp_path / "out")]) == 0
    report = (tmp_path / "out" / "report.md").read_text()
    table_3 = report.split("## Table 3")[1].split("## Graphs")[0]
    dagger_row = next(line for line in table_3.splitlines() if line.startswith("| feedforward (none) |"))
    # Both seeds' runs in one cell: the pooled mean of 900 and 500, its interval spanning both, 2 episodes.
    assert "| 2 (0, 1) |" in dagger_row and "700.0 [500.0, 900.0]" in dagger_row and "(2 ep," in dagger_row
    bc_row = next(line for line in table_3.splitlines() if line.startswith("| feedforward (none, BC) |"))
    assert "| 1 (0) |" in bc_row and "300.0 [300.0, 300.0]" in bc_row
    assert "Missing seeds: feedforward (none, BC): seed 1." in table_3
    assert (tmp_path / "out" / "performance_profiles.png").stat().st_size > 5000


def test_evaluate_regularised_evaluates_every_run(tmp_path):
    def evaluated(*extra):
        done = sweep(tmp_path, "--dry_run", *extra)
        assert done.returncode == 0, done.stderr[-2000:]
        return sorted(line.split("--ckpt_path ")[1].split()[0].split("/")[-3] for line in done.stdout.splitlines()
                      if " evaluate " in line)  # fmt: skip

    assert evaluated() == ["feedforward-none", "feedforward-none-bc"]
    assert evaluated("--evaluate_regularised") == [
        "feedforward-dropout", "feedforward-none", "feedforward-none-bc", "feedforward-weight_decay"]  # fmt: skip


def test_sweep_seeds_give_every_setting_a_folder_per_seed(tmp_path):
    done = sweep(tmp_path, "--seeds", "0", "1", "--dry_run")
    assert done.returncode == 0, done.stderr[-2000:]
    fits = [line for line in done.stdout.splitlines() if " fit " in line]
    assert len(fits) == 2 * 4  # 3 regularisations + BC, per seed
    for seed in (0, 1):
        mine = [line for line in fits if f"{tmp_path}/seed{seed}/" in line]
        assert len(mine) == 4 and all(f"--dagger.seed {seed}" in line for line in mine)


def test_label_efficiency_lists_each_variant_with_its_labels_and_test_return(swept, tmp_path):
    # The sweep's DAgger run, and a copy of it relabelled as an HG-DAgger run that spent fewer labels.
    output, _ = swept
    shutil.copytree(output / "feedforward-none", tmp_path / "dagger")
    shutil.copytree(output / "feedforward-none", tmp_path / "hg")
    history = json.loads((tmp_path / "hg" / "history.json").read_text())
    history["dagger"]["method"] = "hg-dagger"
    history["labels"] = [{"round": 0, "labels": 160, "expert_steps": 160}, {"round": 1, "labels": 7, "expert_steps": 7}]
    for record, total, score in zip(history["rounds"], (160, 167), (500.0, 100.0)):
        record["labels_total"], record["selection_score"] = total, score  # best.ckpt: round 0's
    (tmp_path / "hg" / "history.json").write_text(json.dumps(history))
    assert report_main([str(tmp_path / "dagger"), str(tmp_path / "hg"), "--output", str(tmp_path / "out")]) == 0
    report = (tmp_path / "out" / "report.md").read_text()
    section = report.split("## Label efficiency")[1].split("## Graphs")[0]
    rows = [line for line in section.splitlines() if line.startswith("| DAgger") or line.startswith("| HG-DAgger")]
    assert rows[0].startswith("| DAgger | feedforward | dagger |") and rows[1].startswith(
        "| HG-DAgger | feedforward | hg | 160 | 167 | 167 | 2 |"
    )
    assert "(1 ep," not in section and "/1 |" in rows[1]  # laps out of the one normal-palette episode
    assert "HG-DAgger" not in report.split("## Table 1")[1].split("## Table 2")[0]  # the paper's tables stay DAgger's
    assert (tmp_path / "out" / "label_efficiency.png").stat().st_size > 5000


def test_dagger_against_bc_uses_test_returns_per_round_with_bands_over_seeds(swept, tmp_path):
    output, _ = swept
    for name in ("feedforward-none", "feedforward-none-bc"):
        for seed in (0, 1):  # two training seeds of each, with test returns after every round
            folder = tmp_path / f"seed{seed}" / name
            shutil.copytree(output / name, folder)
            history = json.loads((folder / "history.json").read_text())
            history["test_returns"] = [{"round": r["round"], "returns": [100.0 * (seed + 1), 300.0]}
                                       for r in history["rounds"]]  # fmt: skip
            (folder / "history.json").write_text(json.dumps(history))
    assert report_main([str(tmp_path / "seed0"), str(tmp_path / "seed1"), "--output", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "dagger_vs_bc.png").stat().st_size > 5000
    from dagger_lightning.report import _labels_curve, collect_runs

    runs = [r for r in collect_runs([tmp_path / "seed0", tmp_path / "seed1"]) if r.method == "DAgger"]
    x, y, low, high = _labels_curve(runs, tested=True)
    assert y == [pytest.approx(225.0)] * len(x)  # the mean of both runs' test episodes: 100, 300, 200, 300
    assert all(lo <= 225.0 <= hi for lo, hi in zip(low, high)) and low[0] < high[0]


def test_a_palette_some_seeds_lack_pools_the_runs_that_have_it():
    """A run evaluated on fewer palettes than the others of its setting: each cell pools the runs
    that have the palette and says how many of them there are."""
    from dagger_lightning.report import RunData, table_3

    def run(seed, palettes):
        episodes = lambda score: [{"seed": 1000 + i, "return": score, "lap_finished": True} for i in range(2)]  # noqa: E731
        history = {"dagger": {"seed": seed}}
        return RunData(Path(f"seed{seed}"), "feedforward", "none", "DAgger", history,
                       {"palettes": {p: {"episodes": episodes(score)} for p, score in palettes.items()}})  # fmt: skip

    lines = table_3([run(0, {"normal": 900.0, "random": 800.0}), run(1, {"normal": 700.0, "random": 600.0,
                                                                        "green": 500.0})])  # fmt: skip
    row = next(line for line in lines if line.startswith("| feedforward (none) |")).split(" | ")
    normal, green = row[2], row[2 + PALETTE_NAMES.index("green")]
    assert normal.startswith("800.0 [700.0, 900.0]") and normal.endswith("(4 ep, 4 laps)")
    assert green.startswith("500.0 [500.0, 500.0]") and green.endswith("(2 ep, 1 of 2 runs, 2 laps)")


def test_best_checkpoint_labels_follow_the_round_best_ckpt_holds():
    from dagger_lightning.report import RunData, best_checkpoint_labels, best_checkpoint_record

    rounds = [{"round": float(i), "selection_score": score, "return_mean": score, "labels_total": 1000.0 * (i + 1)}
              for i, score in enumerate([500.0, 920.0, 915.0])]  # fmt: skip
    run = lambda rounds: RunData(Path("run"), "feedforward", "none", "DAgger", {"rounds": rounds}, None)  # noqa: E731
    assert best_checkpoint_labels(run(rounds)) == 2000  # a history from before selected_round: the best score
    kept = [{**r, "selected_round": 2.0 if r["round"] == 2 else r["round"]} for r in rounds]  # a margin kept round 2
    assert best_checkpoint_labels(run(kept)) == 3000
    assert best_checkpoint_record(run(kept))["round"] == 2 and best_checkpoint_record(run(rounds))["round"] == 1
    assert best_checkpoint_record(run([])) is None and best_checkpoint_labels(run([])) == 0


def test_rounds_before_validate_from_have_no_return_and_the_report_skips_them(swept, tmp_path):
    """A run with --dagger.validate_from 1: round 0's record holds its labels but no return; every
    table and graph still renders, and the curves start at the first validated round."""
    output, _ = swept
    for name in ("feedforward-none", "feedforward-none-bc"):
        shutil.copytree(output / name, tmp_path / "runs" / name)
        history = json.loads((tmp_path / "runs" / name / "history.json").read_text())
        history["rounds"][0] = {k: history["rounds"][0][k] for k in ("round", "beta", "dataset_size", "labels_total")}
        history["rounds"][1]["selected_round"] = 1.0  # the first validated round is the first kept
        history["test_returns"] = [{"round": 1, "returns": [300.0]}]
        (tmp_path / "runs" / name / "history.json").write_text(json.dumps(history))
    assert report_main([str(tmp_path / "runs"), "--output", str(tmp_path / "out")]) == 0
    from dagger_lightning.report import _labels_curve, best_checkpoint_labels, collect_runs

    runs = collect_runs([tmp_path / "runs"])
    x, y, _, _ = _labels_curve([r for r in runs if r.method == "DAgger"], tested=True)
    assert y == [pytest.approx(300.0)] and x == [runs[0].history["rounds"][1]["labels_total"]]
    assert all(best_checkpoint_labels(r) == r.history["rounds"][1]["labels_total"] for r in runs)
    assert (tmp_path / "out" / "return_vs_round.png").stat().st_size > 5000

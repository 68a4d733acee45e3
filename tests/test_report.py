"""`sweep` and `report` from small real runs: every table and graph, missing runs, bad folders."""

import json
import subprocess
import sys

import pytest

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
    assert list(evaluation["palettes"]) == ["normal", "green", "purple", "blue", "random"]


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


def test_runs_of_several_seeds_become_mean_and_std():
    from dagger_lightning.report import _cell

    assert _cell([1.0, 3.0]) == "2.000 ± 1.000 (n=2)"
    assert _cell([0.5], percent=True) == "50.0%"
    assert _cell([None, float("nan")]) == "—"

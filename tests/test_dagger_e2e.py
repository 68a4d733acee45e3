"""End to end on the real CarRacing: `fit` through the CLI, then `evaluate` of its checkpoint."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from dagger_lightning.data import AggregateStore

TINY = [
    "--config", "configs/quickstart.yaml",
    "--dagger.rounds", "2",
    "--dagger.epochs_per_round", "1",
    "--dagger.episodes_per_round", "2",
    "--dagger.max_episode_steps", "120",
    "--dagger.validation_episodes", "1",
    "--dagger.num_envs", "1",
    "--dagger.beta", "exponential",
    "--dagger.beta_decay", "0.5",
    "--data.val_every", "2",
    "--trainer.enable_progress_bar", "false",
]  # fmt: skip


def fit(root, *extra):
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", *TINY, "--trainer.default_root_dir", str(root), *extra]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("dagger")
    fit(root)
    return root


def test_aggregate_grows_and_learner_states_are_expert_labelled(run):
    store = AggregateStore(run / "data")
    shards = store.shards()
    assert [s["round"] for s in shards] == [0, 1]
    assert [s["rows"] for s in shards] == [240, 240]  # 2 episodes x 120 steps per round
    (_, meta0), (_, meta1) = store.open()
    assert not meta0["learner_acted"].any()  # round 0: beta = 1
    learner = meta1["learner_acted"].astype(bool)
    assert 0.2 < learner.mean() < 0.8  # round 1: beta = 0.5, a Bernoulli draw per step
    assert np.all(meta1["label"][learner][:, 0] >= 0)  # the expert labelled them


def test_schedule_and_checkpoints(run):
    best = run / "checkpoints" / "best.ckpt"
    last = run / "checkpoints" / "last.ckpt"
    assert best.is_file() and last.is_file()
    state = torch.load(last, weights_only=True)
    dagger = next(v for k, v in state["callbacks"].items() if "DAggerCallback" in k)
    assert [h["beta"] for h in dagger["history"]] == [1.0, 0.5]
    assert dagger["collected_rounds"] == 2


def test_wandb_offline_run_holds_the_round_keys(run):
    files = list((run / "wandb").glob("offline-run-*/run-*.wandb"))
    assert files, "no W&B offline run under the run folder"
    blob = files[0].read_bytes()
    for key in ("dagger/round", "dagger/beta", "dagger/dataset_size", "dagger/return_mean",
                "dagger/return_std", "dagger/learner_fraction", "dagger/expert_agreement", "train/loss"):  # fmt: skip
        assert key.encode() in blob, key


def test_evaluate_reads_the_best_checkpoint(run, tmp_path):
    out = tmp_path / "eval.json"
    cmd = [sys.executable, "-m", "dagger_lightning", "evaluate", "--ckpt_path", str(run / "checkpoints" / "best.ckpt"),
           "--episodes", "1", "--max_episode_steps", "60", "--output", str(out), "--no_progress"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["episodes"][0]["length"] == 60 and "mean_return" in result


def test_resume_ends_with_the_same_aggregate(run, tmp_path):
    fit(tmp_path, "--trainer.max_epochs", "1")  # stops after round 0's training and round 1's collection
    partial = AggregateStore(tmp_path / "data")
    assert [s["round"] for s in partial.shards()] == [0, 1]
    fit(tmp_path, "--ckpt_path", str(tmp_path / "checkpoints" / "last.ckpt"))
    assert AggregateStore(tmp_path / "data").checksum() == AggregateStore(run / "data").checksum()
    state = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=True)
    dagger = next(v for k, v in state["callbacks"].items() if "DAggerCallback" in k)
    assert [h["round"] for h in dagger["history"]] == [0.0, 1.0]  # round 0 was not run again


def test_fresh_run_refuses_a_folder_with_data(run):
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", *TINY, "--trainer.default_root_dir", str(run)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode != 0
    assert "already holds" in done.stderr and "--ckpt_path" in done.stderr

"""End to end on the real CarRacing: `fit` through the CLI, then `evaluate` of its checkpoint."""

import json
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch

from dagger_lightning.data import AggregateStore
from dagger_lightning.runfolder import policy_checkpoints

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
    "--dagger.validate_from", "0",  # the quickstart validates from round 3; these runs have 2 rounds
    "--dagger.snapshot_rounds", "0",  # the quickstart's snapshot costs a validation; the runs that test it set it
    "--data.val_every", "2",
    "--trainer.enable_progress_bar", "false",
]  # fmt: skip


# W&B costs a tiny fit ~1.6 s of its ~12; only the runs whose W&B files a test reads keep it.
NO_WANDB = ["--trainer.logger", "false"]


def fit(root, *extra, wandb=False):
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", *TINY, "--trainer.default_root_dir", str(root),
           *([] if wandb else NO_WANDB), *extra]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("dagger")
    fit(root, "--dagger.keep_rounds", "true", "--dagger.snapshot_rounds", "3", "--dagger.snapshot_rule", "always",
        wandb=True)  # fmt: skip
    return root


def test_aggregate_grows_and_learner_states_are_expert_labelled(run):
    store = AggregateStore(run / "data")
    shards = store.shards()
    assert [(s["round"], s["episodes"], s["rows"]) for s in shards] == [(0, 1, 120)] * 2 + [(1, 1, 120)] * 2
    arrays = store.open()  # one shard per episode, committed as it ended
    meta0, meta1 = (np.concatenate([m for _, m in arrays[i : i + 2]]) for i in (0, 2))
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
    # The round metrics, and best.ckpt logged as a model artefact ("policy-<run id>") with the run's policy.
    for key in ("dagger/round", "dagger/beta", "dagger/dataset_size", "dagger/return_mean",
                "dagger/return_std", "dagger/learner_fraction", "dagger/expert_agreement", "train/loss",
                "dagger/stalled_rate", "dagger/collect_wrong_way_fraction", "policy-", "best.ckpt",
                "dagger/snapshot_score", "policy.json", "round1.ckpt"):  # fmt: skip
        assert key.encode() in blob, key


def test_evaluate_reads_the_best_checkpoint(run, tmp_path):
    out = tmp_path / "eval.json"
    cmd = [sys.executable, "-m", "dagger_lightning", "evaluate", "--ckpt_path", str(run / "checkpoints" / "best.ckpt"),
           "--episodes", "1", "--max_episode_steps", "60", "--output", str(out), "--no_progress"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["episodes"][0]["length"] == 60 and "mean_return" in result


def test_kept_rounds_hold_what_was_validated_and_drive_as_one_ensemble(run, tmp_path):
    folder = run / "checkpoints"
    rounds = [folder / f"round{i}.ckpt" for i in (0, 1)]  # validate_from 0: both rounds validated
    history = json.loads((run / "history.json").read_text())
    selected = int(history["rounds"][-1]["selected_round"])
    kept, best = (torch.load(p, weights_only=True) for p in (rounds[selected], folder / "best.ckpt"))
    assert "optimizer_states" not in kept and "callbacks" not in kept  # weights, not a resume point
    assert kept["state_dict"].keys() == best["state_dict"].keys()
    assert all(torch.equal(kept["state_dict"][k], best["state_dict"][k]) for k in best["state_dict"])
    out = tmp_path / "ensemble.json"
    cmd = [sys.executable, "-m", "dagger_lightning", "evaluate", "--ckpt_path", *map(str, rounds),
           "--episodes", "1", "--max_episode_steps", "60", "--output", str(out), "--no_progress"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["policy"] == " + ".join(map(str, rounds)) and result["members"] == 2
    assert result["episodes"][0]["length"] == 60
    for bad, message in ((tmp_path / "missing.ckpt", "missing.ckpt' does not exist"), (rounds[1], "twice")):
        cmd[cmd.index("--ckpt_path") + 1] = str(bad)
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert done.returncode == 2 and message in done.stderr, done.stderr[-2000:]
    resume = [sys.executable, "-m", "dagger_lightning", "fit", *TINY, *NO_WANDB,
              "--trainer.default_root_dir", str(tmp_path / "resumed"), "--ckpt_path", str(rounds[1])]  # fmt: skip
    done = subprocess.run(resume, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "holds weights only (a --dagger.keep_rounds round)" in done.stderr


def test_policy_file_names_the_snapshot_and_evaluate_drives_it(run, tmp_path):
    # The quickstart's snapshot (its last 3 validated rounds; here rounds 0-1), here by the rule "always".
    policy = json.loads((run / "checkpoints" / "policy.json").read_text())
    history = json.loads((run / "history.json").read_text())
    assert policy == history["policy"] and policy["checkpoints"] == ["round0.ckpt", "round1.ckpt"]
    assert policy["snapshot_rounds"] == [0, 1] and policy["snapshot_rule"] == "always"
    selected = int(history["rounds"][-1]["selected_round"])
    assert policy["best_score"] == history["rounds"][selected]["selection_score"]
    out, named = tmp_path / "eval.json", str(run / "checkpoints" / "policy.json")
    cmd = [sys.executable, "-m", "dagger_lightning", "evaluate", "--ckpt_path", named, "--episodes", "1",
           "--max_episode_steps", "60", "--output", str(out), "--no_progress"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["checkpoints"] == [str(run / "checkpoints" / name) for name in policy["checkpoints"]]
    assert result["members"] == 2
    (tmp_path / "bad.json").write_text("{not json")
    cmd[cmd.index("--ckpt_path") + 1] = str(tmp_path / "bad.json")
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and "is not a run's policy file" in done.stderr, done.stderr[-2000:]
    for text in (json.dumps({"checkpoints": []}), json.dumps(["best.ckpt"]), json.dumps({"checkpoints": [3]})):
        (tmp_path / "bad.json").write_text(text)
        with pytest.raises(ValueError, match="is not a run's policy file"):
            policy_checkpoints(tmp_path / "bad.json")
    with pytest.raises(FileNotFoundError, match="fit writes it after a run's last round"):
        policy_checkpoints(tmp_path / "missing.json")


def test_the_snapshot_is_the_policy_only_within_the_margin(tmp_path):
    fit(tmp_path, "--dagger.snapshot_rounds", "3", "--dagger.snapshot_rule", "margin", "--dagger.selection_margin", "0")
    policy = json.loads((tmp_path / "checkpoints" / "policy.json").read_text())
    kept = policy["snapshot_score"] >= policy["best_score"]
    assert policy["checkpoints"] == (["round0.ckpt", "round1.ckpt"] if kept else ["best.ckpt"])
    assert policy["snapshot_rule"] == "margin" and policy["selection_margin"] == 0.0


def test_ensemble_fits_each_seed_once_and_drives_their_best_checkpoints_as_one(run, tmp_path):
    out = tmp_path / "ensemble"
    shutil.copytree(run, out / "seed0")  # a finished fit of seed 0: kept, not fitted again
    stamp = (out / "seed0" / "checkpoints" / "best.ckpt").stat().st_mtime_ns
    cmd = [sys.executable, "-m", "dagger_lightning", "ensemble", *TINY, *NO_WANDB, "--seeds", "0", "1",
           "--output", str(out), "--episodes", "1", "--max_episode_steps", "60"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "seed 0: fitted (" in done.stdout and "seed 1: fitted in" in done.stdout
    assert (out / "seed0" / "checkpoints" / "best.ckpt").stat().st_mtime_ns == stamp
    bests = [out / f"seed{k}" / "checkpoints" / "best.ckpt" for k in (0, 1)]
    result = json.loads((out / "evaluation.json").read_text())
    assert result["policy"] == " + ".join(map(str, bests)) and result["members"] == 2
    assert result["episodes"][0]["length"] == 60
    assert json.loads((out / "seed1" / "history.json").read_text())["dagger"]["seed"] == 1
    first, second = (torch.load(p, weights_only=True)["state_dict"] for p in bests)
    assert any(not torch.equal(first[k], second[k]) for k in first)  # two seeds, two learners


def test_resume_ends_with_the_same_aggregate(run, tmp_path):
    fit(tmp_path, "--trainer.max_epochs", "1")  # stops after round 0's training and round 1's collection
    partial = AggregateStore(tmp_path / "data")
    assert [s["round"] for s in partial.shards()] == [0, 0, 1, 1]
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


def _fit_stopped_at(root, crash_at, *extra, signal_name="SIGKILL"):
    """A tiny fit that sends itself ``signal_name`` at the crash point ``crash_at`` (faults.py)."""
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", *TINY, "--trainer.default_root_dir", str(root),
           *NO_WANDB, *extra]  # fmt: skip
    env = {**os.environ, "DAGGER_LIGHTNING_CRASH_AT": crash_at, "DAGGER_LIGHTNING_CRASH_SIGNAL": signal_name}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)


def _killed_fit(root, crash_at, *extra):
    done = _fit_stopped_at(root, crash_at, *extra)
    assert done.returncode == -signal.SIGKILL, f"{crash_at} was not reached: {done.stderr[-2000:]}"
    store = AggregateStore(root / "data")
    store.verify()  # what is committed is whole
    return [s["name"] for s in store.shards()]


def _model_and_dagger_state(root):
    state = torch.load(root / "checkpoints" / "last.ckpt", weights_only=True)
    dagger = next(v for k, v in state["callbacks"].items() if "DAggerCallback" in k)
    return state["state_dict"], dagger


def test_sigkill_anywhere_then_resume_gives_the_uninterrupted_run(run, tmp_path):
    last = ["--ckpt_path", "last"]
    # Writes in round 0: the resume point (1), episode 0's frames, meta, final frame and manifest (2-5), episode
    # 1's frames (6).
    assert _killed_fit(tmp_path, "file-write:6") == ["r000-k00-e0000"]
    assert list((tmp_path / "data").glob(".r000-k00-e0001.frames.npy.*.tmp")), "the kill was not mid-write"
    # Resumed: round 0's missing episode, training, then killed after round 1's first episode.
    assert _killed_fit(tmp_path, "episode-committed:2", *last) == ["r000-k00-e0000", "r000-k00-e0001", "r001-k00-e0000"]
    # Resumed: round 1's missing episode, then killed in the middle of round 1's training epoch.
    names = _killed_fit(tmp_path, "train-batch:2", *last)
    assert names == ["r000-k00-e0000", "r000-k00-e0001", "r001-k00-e0000", "r001-k00-e0001"]
    fit(tmp_path, *last)

    store = AggregateStore(tmp_path / "data")
    assert not list((tmp_path / "data").glob(".*.tmp"))  # the half-written file was swept, never read
    seeds = [tuple(s["seeds"]) for s in store.shards()]
    assert len(seeds) == len(set(seeds)) == 4  # every episode once
    # Same aggregate, same weights, same validation returns as the run that was never killed.
    assert store.checksum() == AggregateStore(run / "data").checksum()
    weights, dagger = _model_and_dagger_state(tmp_path)
    ref_weights, ref_dagger = _model_and_dagger_state(run)
    assert dagger["history"] == ref_dagger["history"]
    assert weights.keys() == ref_weights.keys()
    assert all(torch.equal(weights[k], ref_weights[k]) for k in weights)


def test_sigterm_stops_with_a_failing_exit_and_the_resumed_run_is_the_uninterrupted_one(run, tmp_path):
    # A scheduler's stop (SIGTERM) mid-epoch: Lightning finishes the batch and returns; the command
    # must not exit 0 as if the run were done, and what it saved must resume as a kill's does.
    done = _fit_stopped_at(tmp_path, "train-batch:6", "--dagger.keep_rounds", "true", signal_name="SIGTERM")
    assert done.returncode == 128 + signal.SIGTERM, done.stderr[-2000:]
    assert "stopped by SIGTERM" in done.stderr and "--ckpt_path last" in done.stderr
    assert not json.loads((tmp_path / "history.json").read_text())["finished"]
    fit(tmp_path, "--dagger.keep_rounds", "true", "--ckpt_path", "last")
    _same_run(tmp_path, run)


def test_average_rounds_makes_the_last_rounds_mean_the_policy_across_a_kill_and_resume(tmp_path):
    from dagger_lightning.models.ensemble import mean_state

    # keep_rounds too: it must not overwrite the last round's file with the average.
    averaged = ["--dagger.average_rounds", "2", "--dagger.validate_from", "1", "--dagger.keep_rounds", "true",
                "--dagger.snapshot_rounds", "0"]  # fmt: skip
    # Killed in round 1's training (round 0: 4 batches), after round 0's checkpoint was written; then resumed.
    _killed_fit(tmp_path, "train-batch:6", *averaged)
    assert (tmp_path / "checkpoints" / "round0.ckpt").is_file()
    fit(tmp_path, *averaged, "--ckpt_path", "last")
    folder = tmp_path / "checkpoints"
    rounds = [torch.load(folder / f"round{i}.ckpt", weights_only=True)["state_dict"] for i in (0, 1)]
    mean = mean_state(rounds)
    best, last = (torch.load(folder / name, weights_only=True)["state_dict"] for name in ("best.ckpt", "last.ckpt"))
    assert any(not torch.equal(rounds[0][k], rounds[1][k]) for k in mean)  # two rounds, two policies
    for state in (best, last):
        assert state.keys() == mean.keys() and all(torch.equal(state[k], mean[k]) for k in mean)
    history = json.loads((tmp_path / "history.json").read_text())
    assert history["dagger"]["average_rounds"] == 2 and history["finished"]
    first, final = history["rounds"]
    assert "return_mean" not in first  # validate_from 1
    assert (
        final["averaged_rounds"] == 2
        and final["selected_round"] == 1
        and final["best_return"] == final["selection_score"]
    )


def test_ema_policy_is_the_checkpoints_and_resumes_across_a_kill_as_the_uninterrupted_run(tmp_path):
    from dagger_lightning.dagger.averaging import TRAINING_WEIGHTS
    from dagger_lightning.models.base import load_policy

    ema = ["--dagger.ema_decay", "0.9"]
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    _killed_fit(killed, "train-batch:6", *ema)  # in round 1's training (round 0: 4 batches)
    fit(killed, *ema, "--ckpt_path", "last")
    fit(whole, *ema)
    states = [torch.load(root / "checkpoints" / "last.ckpt", weights_only=True) for root in (killed, whole)]
    for key in ("state_dict", TRAINING_WEIGHTS):
        a, b = (state[key] for state in states)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), key
    policy, training = states[1]["state_dict"], states[1][TRAINING_WEIGHTS]
    assert any(not torch.equal(policy[k], training[k]) for k in policy)  # the average is not the weights
    history = [json.loads((root / "history.json").read_text()) for root in (killed, whole)]
    assert history[0]["rounds"] == history[1]["rounds"] and history[1]["dagger"]["ema_decay"] == 0.9
    best = torch.load(whole / "checkpoints" / "best.ckpt", weights_only=True)
    assert TRAINING_WEIGHTS in best  # validated and kept as the average
    loaded = load_policy(whole / "checkpoints" / "last.ckpt").state_dict()  # what evaluate drives
    assert all(torch.equal(loaded[k], policy[k]) for k in policy)


def test_same_seed_gives_the_same_run(run, tmp_path):
    # Killed while writing its first checkpoint (round 0's resume point): nothing half-written is left
    # under the checkpoint's name, no data was committed, and a fresh start then runs as usual.
    assert _killed_fit(tmp_path, "file-write:1") == []
    assert not (tmp_path / "checkpoints" / "last.ckpt").exists()
    assert list((tmp_path / "checkpoints").glob(".last.ckpt.*.tmp"))
    fit(tmp_path)
    assert not list((tmp_path / "checkpoints").glob(".*.tmp"))
    assert AggregateStore(tmp_path / "data").checksum() == AggregateStore(run / "data").checksum()
    weights, dagger = _model_and_dagger_state(tmp_path)
    ref_weights, ref_dagger = _model_and_dagger_state(run)
    assert dagger["history"] == ref_dagger["history"]
    assert all(torch.equal(weights[k], ref_weights[k]) for k in weights)


def test_nan_loss_stops_with_one_sentence_and_keeps_the_checkpoint_and_data(tmp_path):
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", *TINY, "--trainer.default_root_dir", str(tmp_path),
           "--model.lr", "1e30"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith("error: Training loss became nan"), done.stderr[-1500:]
    state = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=True)  # the resume point, whole
    assert all(torch.isfinite(v).all() for v in state["state_dict"].values() if v.is_floating_point())
    store = AggregateStore(tmp_path / "data")
    store.verify()
    assert store.num_episodes() == 2  # round 0 is kept


def test_damaged_shard_is_named_before_training_uses_it(run, tmp_path):
    shutil.copytree(run, tmp_path / "run")
    frames = sorted((tmp_path / "run" / "data").glob("r001-*.frames.npy"))[0]
    with open(frames, "r+b") as f:  # flip one byte of one frame
        f.seek(-100, os.SEEK_END)
        byte = f.read(1)
        f.seek(-100, os.SEEK_END)
        f.write(bytes([byte[0] ^ 0xFF]))
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", *TINY, "--trainer.default_root_dir", str(tmp_path / "run"),
           "--ckpt_path", "last", "--dagger.rounds", "3"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: Data file") and frames.name in last and "fails its checksum" in last, last


# -- epochs_per_round 2, as the shipped configs train (Lightning reloads loaders by epoch index) --
TWO_EPOCHS = ["--dagger.epochs_per_round", "2"]


@pytest.fixture(scope="module")
def run_two_epochs(tmp_path_factory):
    root = tmp_path_factory.mktemp("dagger-e2")
    fit(root, *TWO_EPOCHS)
    return root


def _same_run(root, reference):
    assert AggregateStore(root / "data").checksum() == AggregateStore(reference / "data").checksum()
    weights, dagger = _model_and_dagger_state(root)
    ref_weights, ref_dagger = _model_and_dagger_state(reference)
    assert dagger["history"] == ref_dagger["history"]
    assert dagger["epochs"] == ref_dagger["epochs"]
    assert all(torch.equal(weights[k], ref_weights[k]) for k in ref_weights)


def test_two_epoch_rounds_resume_mid_round_and_at_the_resume_point(run_two_epochs, tmp_path):
    # Two batches an epoch: batch 3 is the first of round 0's second epoch (a kill mid-round).
    assert _killed_fit(tmp_path, "train-batch:3", *TWO_EPOCHS) == ["r000-k00-e0000", "r000-k00-e0001"]
    # Resumed, then killed the moment round 1's resume point is written (the resumed process's first).
    assert _killed_fit(tmp_path, "resume-point:1", *TWO_EPOCHS, "--ckpt_path", "last") == [
        "r000-k00-e0000", "r000-k00-e0001"]  # fmt: skip
    fit(tmp_path, *TWO_EPOCHS, "--ckpt_path", "last")
    _same_run(tmp_path, run_two_epochs)


def test_killed_while_collecting_then_resumed_trains_each_later_round_on_its_own_aggregate(tmp_path):
    # Three rounds of two epochs: killed during round 1's collection, the resumed run must still train
    # round 2's first epoch on D_2 (the loaders' rebuild once followed the resume, a round late).
    three = [*TWO_EPOCHS, "--dagger.rounds", "3"]
    fit(tmp_path / "reference", *three)
    assert _killed_fit(tmp_path / "run", "episode-committed:3", *three) == [
        "r000-k00-e0000", "r000-k00-e0001", "r001-k00-e0000"]  # fmt: skip
    fit(tmp_path / "run", *three, "--ckpt_path", "last")
    _same_run(tmp_path / "run", tmp_path / "reference")


def test_reinit_each_round_rolls_out_the_trained_policy(tmp_path):
    # pi_1 mixes the expert with the learner trained on D_0: round 1's resume point (the
    # weights its rollouts use) must hold round 0's trained weights, which best.ckpt saved.
    root = tmp_path / "run"
    assert _killed_fit(root, "resume-point:2", "--dagger.reinit_each_round", "true") == [
        "r000-k00-e0000", "r000-k00-e0001"]  # fmt: skip
    resume_point = torch.load(root / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    trained = torch.load(root / "checkpoints" / "best.ckpt", weights_only=True)["state_dict"]
    assert all(torch.equal(resume_point[k], trained[k]) for k in trained)
    # Resumed, the round is collected with those weights and training restarts from fresh ones, with a
    # fresh optimiser (Lightning restores the old one's moments after the callback has made it).
    fit(root, "--dagger.reinit_each_round", "true", "--ckpt_path", "last")
    final = torch.load(root / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert not torch.equal(final["trunk.0.0.weight"], trained["trunk.0.0.weight"])
    fit(tmp_path / "reference", "--dagger.reinit_each_round", "true")
    _same_run(root, tmp_path / "reference")


def test_run_seed_decides_initialisation_and_batch_order(tmp_path):
    # --dagger.seed alone used to leave seed_everything at the config's 0: same weights, same order.
    initial = {}
    for seed in (0, 1):
        root = tmp_path / f"seed{seed}"
        assert _killed_fit(root, "resume-point:1", "--dagger.seed", str(seed)) == []
        initial[seed] = torch.load(root / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
        config = (root / "config.yaml").read_text()
        assert f"seed_everything: {seed}\n" in config  # PL_GLOBAL_SEED: the datamodule's shuffling seed
    assert not torch.equal(initial[0]["trunk.0.0.weight"], initial[1]["trunk.0.0.weight"])


def test_closing_block_names_files_that_exist(run, tmp_path):
    from dagger_lightning.closing import closing_block
    from dagger_lightning.evaluation.evaluate import main as evaluate_main

    folder = tmp_path / "run"
    shutil.copytree(run, folder)
    # A run's rounds driven as one, as `make run` drives rounds 4-6: the block names and films both.
    members = [str(folder / "checkpoints" / f"round{i}.ckpt") for i in (0, 1)]
    assert evaluate_main(["--ckpt_path", *members, "--episodes", "2", "--max_episode_steps", "60", "--no_progress",
                          "--output", str(folder / "evaluation.json")]) == 0  # fmt: skip
    text, files = closing_block(folder, (880.0, 930.0))
    assert "Learner" in text and "Expert" in text and "Expected (README) 880-930: this run is below" in text
    assert f"wandb sync {sorted((folder / 'wandb').glob('offline-run-*'))[-1]}" in text  # the newest W&B run
    assert [str(files[f"policy, member {i} of 2"]) for i in (1, 2)] == members
    assert {"video (first test track)", "report"} <= set(files)
    for name, path in files.items():
        assert path.is_file() and path.stat().st_size > 0, name
        assert str(path) in text


def test_palette_mixture_with_augmentations_end_to_end(tmp_path):
    from dagger_lightning.envs import make_env

    fit(tmp_path, "--dagger.palette", "[normal, random]", "--model.augment", "[netrand, shift]",
        "--model.normalize", "frame", "--dagger.episodes_per_round", "3",
        "--dagger.collect_decode", "argmax", "--dagger.selection_margin", "2000",
        "--dagger.lr_schedule", "cosine", *TWO_EPOCHS)  # fmt: skip
    store = AggregateStore(tmp_path / "data")
    meta = np.concatenate([m for _, m in store.open()])
    drawn = {int(s): p.decode() for s, p in zip(meta["seed"], meta["palette"])}
    env = make_env(["normal", "random"])
    assert drawn == {seed: env.reset(seed=seed)[1]["palette"] for seed in drawn}  # each episode's own draw
    history = json.loads((tmp_path / "history.json").read_text())
    assert history["dagger"]["palette"] == ["normal", "random"]
    for record in history["rounds"]:  # validation reports each training palette on its own
        assert {"return_normal", "return_random", "selection_score"} <= set(record)
        assert record["selection_score"] == pytest.approx((record["return_normal"] + record["return_random"]) / 2)
    assert history["hparams"]["augment"] == ["netrand", "shift"]
    rates = [e["lr"] for e in history["epochs"]]  # each round's two epochs: down the cosine, then restarted
    assert history["dagger"]["lr_schedule"] == "cosine" and len(rates) == 4
    assert history["hparams"]["lr"] > rates[0] > rates[1] and rates[1] < rates[2] and rates[2] > rates[3]
    assert history["dagger"]["collect_decode"] == "argmax" and history["hparams"]["steering_decode"] == "expected"
    # A margin wider than any return's range: every round replaces best.ckpt, so it holds the last round.
    assert [r["selected_round"] for r in history["rounds"]] == [r["round"] for r in history["rounds"]]


def test_an_action_set_of_two_gas_levels_fits_on_its_own_labels(tmp_path):
    # The action set of the README's ceiling: its levels are a tuple in the run and a list in the manifest.
    fit(tmp_path, "--model.steering_buckets", "21", "--model.gas", "[0.5, 1.0]")
    assert json.loads((tmp_path / "history.json").read_text())["finished"] is True
    labels = np.concatenate([m for _, m in AggregateStore(tmp_path / "data").open()])["label"]
    assert labels[:, 0].max() <= 20 and labels[:, 1].max() <= 3  # 21 buckets; coast, gas 0.5, gas 1.0, brake
    assert (labels[:, 1] == 2).any()  # the expert's full gas from a standstill is the gas 1.0 class


def test_smile_survives_sigkill_and_counts_its_labels(tmp_path):
    # Round 2 mixes the expert with the learners collected in rounds 1 and 2; round 1's
    # snapshot lives in the callback's state, so a kill in round 2 must not lose it.
    smile = ["--dagger.method", "smile", "--dagger.rounds", "3", "--dagger.max_episode_steps", "80",
             "--dagger.test_episodes", "1", "--dagger.collect_decode", "null"]  # fmt: skip
    fit(tmp_path / "reference", *smile)
    # Commits: round 0's episodes (1, 2), round 1's (3, 4), round 2's first (5).
    names = _killed_fit(tmp_path / "run", "episode-committed:5", *smile)
    assert names[-1] == "r002-k00-e0000" and len(names) == 5
    fit(tmp_path / "run", *smile, "--ckpt_path", "last")
    _same_run(tmp_path / "run", tmp_path / "reference")
    history = json.loads((tmp_path / "run" / "history.json").read_text())
    store = AggregateStore(tmp_path / "run" / "data")
    assert history["dagger"]["method"] == "smile"
    for entry in history["labels"]:
        assert (entry["labels"], entry["expert_steps"]) == store.round_counts(entry["round"])
    assert history["labels"][0]["labels"] == history["labels"][0]["expert_steps"]  # round 0: the demonstration
    assert 0 < history["labels"][2]["expert_steps"] < history["labels"][2]["labels"]  # round 2: a mixture
    assert [r["labels_total"] for r in history["rounds"]] == list(np.cumsum([e["labels"] for e in history["labels"]]))
    # One test episode per round (test seed 1000), reported beside the validation return.
    assert [t["round"] for t in history["test_returns"]] == [0, 1, 2]
    for record, test in zip(history["rounds"], history["test_returns"]):
        assert len(test["returns"]) == 1 and record["test_return_mean"] == pytest.approx(test["returns"][0])


def test_forward_training_labels_one_segment_a_round_survives_sigkill_and_evaluates_by_the_step(tmp_path):
    from dagger_lightning.dagger.methods import SegmentedPolicy, load_learner
    from dagger_lightning.evaluation.evaluate import evaluate

    # 3 rounds of 60 steps: segments of 20. Round 0 is the demonstration; round r labels steps
    # [20r, 20r + 20) and its episodes end there. Segment 0's network is frozen in round 1's state.
    # The quickstart keeps its rounds as a snapshot, which forward training refuses (a network per segment).
    forward = ["--dagger.method", "forward-training", "--dagger.rounds", "3", "--dagger.max_episode_steps", "60",
               "--dagger.test_episodes", "1", "--dagger.collect_decode", "null",
               "--dagger.keep_rounds", "false", "--dagger.snapshot_rounds", "0"]  # fmt: skip
    fit(tmp_path / "reference", *forward)
    names = _killed_fit(tmp_path / "run", "episode-committed:5", *forward)
    assert names[-1] == "r002-k00-e0000" and len(names) == 5
    fit(tmp_path / "run", *forward, "--ckpt_path", "last")
    _same_run(tmp_path / "run", tmp_path / "reference")
    store = AggregateStore(tmp_path / "run" / "data")
    for shard, (_, meta) in zip(store.shards(), store.open()):
        r = shard["round"]
        expected = np.arange(60) if r == 0 else np.arange(20 * r, 20 * r + 20)
        assert np.array_equal(meta["step"], expected), (shard["name"], meta["step"])
        assert not meta["learner_acted"].any()  # the expert drives what it labels
    history = json.loads((tmp_path / "run" / "history.json").read_text())
    assert [e["labels"] for e in history["labels"]] == [120, 40, 40]
    assert history["labels"][1]["segment_length"] == 20
    learner = load_learner(tmp_path / "run" / "checkpoints" / "last.ckpt")
    assert isinstance(learner, SegmentedPolicy) and len(learner.segments) == 3
    frozen = [torch.cat([p.flatten() for p in net.parameters()]) for net in learner.segments]
    assert not torch.equal(frozen[0], frozen[1]) and not torch.equal(frozen[1], frozen[2])
    summary = evaluate(ckpt_path=tmp_path / "run" / "checkpoints" / "last.ckpt", episodes=1, seed=1000,
                       max_episode_steps=60, num_envs=1, progress=False)  # fmt: skip
    assert summary["episodes"][0]["length"] == 60


def test_full_disk_stops_with_one_sentence_and_resume_ends_as_the_uninterrupted_run(run, tmp_path):
    # Writes in round 0: the resume point (1), episode 0's frames, meta, final frame and manifest (2-5),
    # episode 1's (6-9).
    cmd = [sys.executable, "-m", "dagger_lightning", "fit", *TINY, "--trainer.default_root_dir", str(tmp_path)]
    env = {**os.environ, "DAGGER_LIGHTNING_DISK_FULL_AT": "file-write:7"}  # episode 1's meta
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: No space left to write '{tmp_path / 'data'}/r000-k00-e0001.meta.npy'"), last
    assert "--ckpt_path last" in last and "Traceback" not in done.stderr
    store = AggregateStore(tmp_path / "data")
    store.verify()
    assert [s["name"] for s in store.shards()] == ["r000-k00-e0000"]  # what was committed is kept, whole
    assert not list((tmp_path / "data").glob(".*.tmp"))
    fit(tmp_path, "--ckpt_path", "last")  # space freed
    _same_run(tmp_path, run)


def test_a_file_size_limit_is_one_sentence_and_leaves_nothing_half_written(tmp_path):
    import resource

    def limit():  # a real EFBIG: every file over 1 MB fails, the first being round 0's resume point
        resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))

    cmd = [sys.executable, "-m", "dagger_lightning", "fit", *TINY, "--trainer.default_root_dir", str(tmp_path),
           "--trainer.logger", "false"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, preexec_fn=limit)
    assert done.returncode == 2, done.stderr[-2000:]
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: No space left to write '{tmp_path / 'checkpoints' / 'last.ckpt'}'"), last
    assert not list(tmp_path.rglob(".*.tmp")) and not (tmp_path / "checkpoints" / "last.ckpt").exists()


# -- Minari: export the aggregate, load it with minari, train from it --------------------
@pytest.fixture
def minari_home(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))  # the subprocesses inherit it
    return tmp_path / "minari"


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "dagger_lightning", *args], capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def test_minari_export_round_trips_frames_actions_rewards_and_extras(run, minari_home):
    import minari

    done = _cli("export", str(run), "--dataset-id", "dagger_lightning/tiny-v0", "--no_progress")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "4 episodes, 480 steps" in done.stdout
    dataset = minari.load_dataset("dagger_lightning/tiny-v0")
    assert str(minari_home) in dataset.spec.data_path
    assert dataset.total_episodes == 4 and dataset.total_steps == 480
    assert "PID expert" in dataset.storage.metadata["description"]
    stored = list(AggregateStore(run / "data").episodes())
    metadata = list(dataset.storage.get_episode_metadata(range(4)))
    for episode, mine, meta in zip(dataset.iterate_episodes(), stored, metadata):
        np.testing.assert_array_equal(episode.observations[:-1], mine.frames)  # lossless
        np.testing.assert_array_equal(episode.observations[-1], mine.final_frame)
        np.testing.assert_array_equal(episode.actions, mine.meta["expert_action"])
        np.testing.assert_array_equal(episode.rewards, mine.meta["reward"].astype(np.float64))
        assert not episode.terminations.any() and episode.truncations[-1] and episode.truncations.sum() == 1
        np.testing.assert_array_equal(episode.infos["learner_acted"][:-1], mine.meta["learner_acted"].astype(bool))
        assert list(episode.infos["step"]) == list(range(121))
        assert meta["seed"] == int(mine.meta["seed"][0]) and meta["options"] == {"palette": "normal"}
    rounds = [int(e.infos["round"][0]) for e in dataset.iterate_episodes()]
    assert rounds == [0, 0, 1, 1] and sum(e.infos["learner_acted"].sum() for e in dataset.iterate_episodes()) > 0
    # The id is taken: refused in one sentence, the dataset untouched; --force replaces it.
    again = _cli("export", str(run), "--dataset-id", "dagger_lightning/tiny-v0", "--no_progress")
    assert again.returncode == 2 and again.stderr.strip().splitlines()[-1].startswith(
        "error: A Minari dataset 'dagger_lightning/tiny-v0' exists already")  # fmt: skip
    assert minari.load_dataset("dagger_lightning/tiny-v0").total_steps == 480


def test_behaviour_cloning_from_a_minari_dataset(run, minari_home, tmp_path):
    from dagger_lightning.data.minari_io import export_run

    export_run(run, "dagger_lightning/bc-v0", progress=False)
    root = tmp_path / "bc"
    done = _cli("fit", "--config", "configs/quickstart.yaml", "--data.minari_dataset", "dagger_lightning/bc-v0",
                "--dagger.rounds", "1", "--dagger.validate_from", "0", "--dagger.epochs_per_round", "1",
                "--dagger.validation_episodes", "1",
                "--dagger.max_episode_steps", "60", "--dagger.num_envs", "1", "--trainer.enable_progress_bar",
                "false", "--trainer.default_root_dir", str(root))  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    imported = list(AggregateStore(root / "data").episodes())
    original = list(AggregateStore(run / "data").episodes())
    assert len(imported) == 4  # D_0 is the dataset: no expert rollouts in round 0
    for mine, theirs in zip(imported, original):
        np.testing.assert_array_equal(mine.frames, theirs.frames)
        np.testing.assert_array_equal(mine.meta["label"], theirs.meta["label"])  # same action set, same labels
        assert mine.meta["palette"][0] == b"normal" and mine.meta["round"][0] == 0
    history = json.loads((root / "history.json").read_text())
    assert history["labels"][0]["labels"] == 480 and len(history["rounds"]) == 1
    assert (root / "checkpoints" / "best.ckpt").is_file()
    # Once D_0 is imported the run no longer needs the dataset (a resume, another machine); a fresh run does.
    from dagger_lightning.data import AggregatedDataModule

    AggregatedDataModule(data_dir=str(root / "data"), minari_dataset="dagger_lightning/gone-v0").setup("fit")
    with pytest.raises(FileNotFoundError, match="'dagger_lightning/gone-v0' is not a local Minari dataset"):
        AggregatedDataModule(data_dir=str(tmp_path / "fresh"), minari_dataset="dagger_lightning/gone-v0").setup("fit")


def test_a_dataset_of_another_shape_or_none_is_refused_in_one_sentence(minari_home, tmp_path):
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    from dagger_lightning.data.minari_io import load_checked

    box = gym.spaces.Box(-1, 1, (4,), np.float32)
    buffer = EpisodeBuffer(observations=np.zeros((3, 4), np.float32), actions=np.zeros((2, 4), np.float32),
                           rewards=[0.0, 0.0], terminations=[False, True], truncations=[False, False])  # fmt: skip
    minari.create_dataset_from_buffers("other/pendulum-v0", [buffer], observation_space=box, action_space=box)
    with pytest.raises(ValueError, match=r"^Minari dataset 'other/pendulum-v0' has observations Box.*needs"):
        load_checked("other/pendulum-v0")
    done = _cli("fit", "--config", "configs/quickstart.yaml", "--data.minari_dataset", "other/missing-v0",
                "--trainer.default_root_dir", str(tmp_path / "run"))  # fmt: skip
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("error: --data.minari_dataset 'other/missing-v0' is not a local Minari dataset"), last
    assert "other/pendulum-v0" in last and not (tmp_path / "run" / "data").exists()


def test_export_waits_for_no_writer(run, minari_home):
    from dagger_lightning.data.minari_io import export_run
    from dagger_lightning.runfolder import RunLock, RunLockedError

    with RunLock(run):  # a fit still writing the folder
        with pytest.raises(RunLockedError, match=f"in use by process {os.getpid()}; wait for it to end, then export"):
            export_run(run, "dagger_lightning/locked-v0", progress=False)


# -- a human at the keyboard: `drive`, then `fit --ckpt_path last` trains on the takeovers ------
def test_drive_records_the_takeovers_and_fit_continues_with_them(run, tmp_path):
    root = tmp_path / "run"
    shutil.copytree(run, root, ignore=shutil.ignore_patterns("wandb"))
    keys = tmp_path / "keys.json"  # posted into pygame's event queue, as the keyboard's events are
    keys.write_text(json.dumps([[20, "press", "up"], [20, "press", "left"], [45, "release", "left"],
                                [60, "release", "up"], [80, "press", "down"], [90, "release", "down"]]))  # fmt: skip
    shot = tmp_path / "drive.png"
    done = _cli("drive", "--ckpt_path", str(root / "checkpoints" / "last.ckpt"), "--keys", str(keys), "--fps", "0",
                "--max_episode_steps", "120", "--screenshot", str(shot))  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert "50 takeover states recorded" in done.stdout and shot.stat().st_size > 10_000
    store = AggregateStore(root / "data")
    (human,) = [s for s in store.shards() if s.get("source") == "human"]
    assert human["name"] == "r002-k00-h0000" and human["rows"] == 50  # before round 2, the one to collect next
    (episode,) = [e for e in store.episodes() if e.shard == human["name"]]
    assert list(episode.meta["step"]) == [*range(20, 60), *range(80, 90)]
    assert not episode.meta["learner_acted"].any()
    expected = np.array([[-1, 1, 0]] * 25 + [[0, 1, 0]] * 15 + [[0, 0, 0.8]] * 10, dtype=np.float32)
    np.testing.assert_array_equal(episode.meta["expert_action"], expected)  # the human's actions are the labels
    steer = episode.meta["label"][:, 0]
    assert steer[0] == 0 and steer[30] == 5 and episode.final_frame is not None
    # Continued with one more round: round 2 is collected, and the takeovers are kept and trained on. Killed
    # after round 2's first episode, the resumed run keeps it, and still starts from the finished run's state.
    extend = ["--ckpt_path", "last", "--dagger.rounds", "3"]
    assert _killed_fit(root, "episode-committed:1", *extend)[-2:] == ["r002-k00-e0000", "r002-k00-h0000"]
    fit(root, *extend)
    history = json.loads((root / "history.json").read_text())
    assert [r["round"] for r in history["rounds"]] == [0, 1, 2]
    assert history["labels"][2]["labels"] == 240 + 50  # two 120-step episodes and the takeovers
    assert history["rounds"][2]["dataset_size"] == 480 + 240 + 50
    assert human["name"] in {s["name"] for s in AggregateStore(root / "data").shards()}
    assert [s["name"] for s in AggregateStore(root / "data").shards() if s["round"] == 2] == [
        "r002-k00-e0000", "r002-k00-e0001", "r002-k00-h0000"]  # fmt: skip
    assert history["epochs"][-1]["epoch"] == 2 and len(history["epochs"]) == 3  # not trained again from epoch 0


def test_drive_refuses_a_missing_checkpoint_or_a_bad_key_script_in_one_sentence(run, tmp_path, capsys):
    from dagger_lightning.drive import main as drive_main

    missing = str(tmp_path / "nope.ckpt")
    assert drive_main(["--ckpt_path", missing]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: --ckpt_path {missing!r} does not exist; pass a checkpoint `fit` wrote."
    keys = tmp_path / "keys.json"
    keys.write_text('[[3, "press", "space"]]')
    assert drive_main(["--ckpt_path", str(run / "checkpoints" / "last.ckpt"), "--keys", str(keys)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: --keys {str(keys)!r} is not a list of [step, 'press'|'release', one of left"), err
    assert not list((run / "data").glob("*-h*"))  # nothing recorded
    loose = tmp_path / "loose" / "checkpoints"  # a checkpoint copied out of its run folder
    loose.mkdir(parents=True)
    shutil.copy(run / "checkpoints" / "last.ckpt", loose)
    assert drive_main(["--ckpt_path", str(loose / "last.ckpt")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {str(tmp_path / 'loose')!r} is not a run folder (it has no history.json)"), err
    assert not (tmp_path / "loose" / "data").exists() and not (tmp_path / "loose" / ".lock").exists()

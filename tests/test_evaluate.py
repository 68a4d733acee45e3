import json
import subprocess
import sys

import pytest

from dagger_lightning.evaluation.evaluate import evaluate, main, summary_line


def test_json_has_the_contract_fields(tmp_path):
    out = tmp_path / "out.json"
    assert main(["--policy", "expert", "--episodes", "2", "--seed", "1000", "--palette", "purple",
                 "--max_episode_steps", "200", "--output", str(out), "--no_progress"]) == 0  # fmt: skip
    result = json.loads(out.read_text())
    assert {"policy", "palette", "seed", "episodes", "mean_return", "std_return", "min_return"} <= set(result)
    assert result["palette"] == "purple" and result["seed"] == 1000
    assert [e["seed"] for e in result["episodes"]] == [1000, 1001]
    assert {"seed", "return", "length", "lap_finished"} <= set(result["episodes"][0])
    assert result["episodes"][0]["palette"] == "purple"
    # The expert neither stalls nor turns round; the counts are there per episode and in all.
    assert [(e["stalled_steps"], e["wrong_way_steps"]) for e in result["episodes"]] == [(0, 0), (0, 0)]
    assert result["failures"]["stalled"] == result["failures"]["wrong_way"] == 0


def test_palette_all_nests_every_palette(tmp_path):
    out = tmp_path / "all.json"
    assert main(["--palette", "all", "--episodes", "1", "--max_episode_steps", "50", "--output", str(out),
                 "--no_progress"]) == 0  # fmt: skip
    result = json.loads(out.read_text())
    assert list(result["palettes"]) == ["normal", "green", "purple", "blue", "random", "color", "color3"]


def test_ambiguous_random_draws_are_counted_not_dropped():
    result = evaluate(policy="expert", palette="random", episodes=80, seed=1000, max_episode_steps=3, progress=False)
    episodes = result["episodes"]
    ambiguous = [e for e in episodes if e["colour_gap"] < 30]
    assert 0 < len(ambiguous) < len(episodes) / 4  # ~2% of gymnasium's draws
    amb = result["ambiguous"]
    assert amb["episodes"] == len(ambiguous) and amb["share"] == len(ambiguous) / len(episodes)
    clear = [e["return"] for e in episodes if e["colour_gap"] >= 30]
    assert amb["mean_return_clear"] == pytest.approx(sum(clear) / len(clear), abs=1e-3)
    assert result["mean_return"] == pytest.approx(sum(e["return"] for e in episodes) / len(episodes), abs=1e-3)
    assert f"{len(ambiguous)}/80 episodes with road and background within 30" in summary_line(result)


def test_quantised_expert_drives_a_lap():
    result = evaluate(policy="expert-quantised", episodes=1, seed=1000, progress=False)
    assert result["episodes"][0]["lap_finished"] and result["mean_return"] > 850


def test_bad_palette_and_policy_exit_nonzero_with_one_sentence():
    for flag, value, expected in (("--palette", "pink", "valid palettes are"), ("--policy", "human", "valid policies")):
        done = subprocess.run([sys.executable, "-m", "dagger_lightning", "evaluate", flag, value],
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        assert done.returncode == 2
        assert expected in done.stderr and done.stderr.count("\n") == 1


def test_unwritable_output_is_refused_before_any_episode(tmp_path, capsys):
    target = tmp_path / "missing" / "out.json"
    assert main(["--episodes", "1", "--output", str(target), "--no_progress"]) == 2
    assert "cannot be written" in capsys.readouterr().err
    assert not target.exists()


def test_video_and_attention_pictures(tmp_path):
    import lightning as L

    from dagger_lightning.models import AttentionPolicy

    policy = AttentionPolicy()
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, max_epochs=0)
    trainer.strategy.connect(policy)
    trainer.save_checkpoint(tmp_path / "attention.ckpt")
    result = evaluate(
        ckpt_path=str(tmp_path / "attention.ckpt"),
        episodes=1,
        max_episode_steps=30,
        video_dir=str(tmp_path / "videos"),
        attention_dir=str(tmp_path / "attention"),
        progress=False,
    )
    assert result["episodes"][0]["length"] == 30
    assert (tmp_path / "videos" / "normal_seed1000.mp4").stat().st_size > 1000
    assert (tmp_path / "videos" / "normal_seed1000.png").stat().st_size > 1000  # the frame strip
    assert (tmp_path / "attention" / "normal_seed1000.png").read_bytes()[:4] == b"\x89PNG"


def test_fewer_episodes_than_envs(tmp_path):
    # An env of the vector env that gets no episode must still be reset before the others step.
    result = evaluate(policy="expert", episodes=1, num_envs=2, max_episode_steps=40, progress=False)
    assert [e["length"] for e in result["episodes"]] == [40]


def test_wandb_flag_logs_the_results_as_a_table(tmp_path):
    assert main(["--episodes", "1", "--max_episode_steps", "20", "--palette", "all", "--no_progress",
                 "--wandb", str(tmp_path)]) == 0  # fmt: skip
    files = list(tmp_path.glob("wandb/offline-run-*/run-*.wandb"))
    assert files, "no offline W&B run"
    blob = files[0].read_bytes()
    assert b"evaluate/results" in blob and b"table" in blob
    assert b"evaluate/color3/mean_return" in blob


def test_palette_all_drives_every_palette_in_one_set_of_workers_with_the_same_episodes(monkeypatch):
    import dagger_lightning.evaluation.evaluate as module

    made = []
    original = module.make_vector_env
    monkeypatch.setattr(module, "make_vector_env", lambda *a, **k: made.append(a) or original(*a, **k))
    assert main(["--episodes", "2", "--max_episode_steps", "30", "--palette", "all", "--no_progress"]) == 0
    assert len(made) == 1  # started once, not once per palette
    cache = {}
    try:
        shared = [evaluate(palette=p, episodes=2, max_episode_steps=30, progress=False, env_cache=cache)
                  for p in ("green", "color3")]  # fmt: skip
    finally:
        for envs in cache.values():
            envs.close()
    fresh = evaluate(palette="color3", episodes=2, max_episode_steps=30, progress=False)
    assert shared[1]["episodes"] == fresh["episodes"]  # returns, palette and its colours (colour_gap) alike
    assert [e["palette"] for e in shared[0]["episodes"]] == ["green"] * 2
    assert [e["colour_gap"] for e in shared[0]["episodes"]] != [e["colour_gap"] for e in fresh["episodes"]]


def test_steering_decode_overrides_the_checkpoint_and_is_recorded(tmp_path, capsys):
    import lightning as L

    from dagger_lightning.models import FeedForwardPolicy

    policy = FeedForwardPolicy()  # trained with the default, expected
    trainer = L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, max_epochs=0)
    trainer.strategy.connect(policy)
    trainer.save_checkpoint(tmp_path / "ff.ckpt")
    for decode in (None, "argmax"):
        result = evaluate(ckpt_path=str(tmp_path / "ff.ckpt"), episodes=1, max_episode_steps=5, progress=False,
                          steering_decode=decode)  # fmt: skip
        assert result["steering_decode"] == (decode or "expected")
    assert main(["--policy", "expert", "--steering_decode", "argmax", "--episodes", "1", "--no_progress"]) == 2
    assert "--steering_decode and --test_draws apply to a learner's checkpoint" in capsys.readouterr().err
    drawn = []  # the draws each act averaged over
    original = FeedForwardPolicy._drawn_logits
    FeedForwardPolicy._drawn_logits = lambda self, frames, draws: drawn.append(draws) or original(self, frames, draws)
    try:
        # In this process (num_envs 1), where the patch is: env workers drive with their own copies.
        result = evaluate(ckpt_path=str(tmp_path / "ff.ckpt"), episodes=1, max_episode_steps=5, progress=False,
                          test_draws=3, num_envs=1)  # fmt: skip
    finally:
        FeedForwardPolicy._drawn_logits = original
    assert result["test_draws"] == 3 and len(result["episodes"]) == 1
    assert drawn and set(drawn) == {3}  # every step of the episode acted on the average
    with pytest.raises(ValueError, match="--test_draws must be >= 0 and needs a classification policy's checkpoint"):
        evaluate(ckpt_path=str(tmp_path / "ff.ckpt"), episodes=1, max_episode_steps=5, progress=False, test_draws=-1)

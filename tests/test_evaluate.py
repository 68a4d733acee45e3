import json
import subprocess
import sys

from dagger_lightning.evaluation.evaluate import evaluate, main


def test_json_has_the_contract_fields(tmp_path):
    out = tmp_path / "out.json"
    assert main(["--policy", "expert", "--episodes", "2", "--seed", "1000", "--palette", "purple",
                 "--max_episode_steps", "200", "--output", str(out), "--no_progress"]) == 0  # fmt: skip
    result = json.loads(out.read_text())
    assert {"policy", "palette", "seed", "episodes", "mean_return", "std_return", "min_return"} <= set(result)
    assert result["palette"] == "purple" and result["seed"] == 1000
    assert [e["seed"] for e in result["episodes"]] == [1000, 1001]
    assert set(result["episodes"][0]) == {"seed", "return", "length", "lap_finished"}


def test_palette_all_nests_every_palette(tmp_path):
    out = tmp_path / "all.json"
    assert main(["--palette", "all", "--episodes", "1", "--max_episode_steps", "50", "--output", str(out),
                 "--no_progress"]) == 0  # fmt: skip
    result = json.loads(out.read_text())
    assert list(result["palettes"]) == ["normal", "green", "purple", "blue", "random"]


def test_quantised_expert_drives_a_lap():
    result = evaluate(policy="expert-quantised", episodes=1, seed=1000, progress=False)
    assert result["episodes"][0]["lap_finished"] and result["mean_return"] > 850


def test_bad_palette_and_policy_exit_nonzero_with_one_sentence():
    for flag, value, expected in (("--palette", "pink", "valid palettes are"), ("--policy", "human", "valid policies")):
        done = subprocess.run([sys.executable, "-m", "dagger_lightning", "evaluate", flag, value],
                              capture_output=True, text=True, timeout=120)  # fmt: skip
        assert done.returncode == 2
        assert expected in done.stderr and done.stderr.count("\n") == 1

"""Wall time and test score of the README's main job, as `make run` runs it: `fit --config
configs/quickstart.yaml`, then `evaluate` of its policy (checkpoints/policy.json: rounds 4-6 as
one) on the 40 test seeds from 1000 (the targets: fit + evaluate <= 8 minutes, >= 910 with no
episode under 700). ~8 min here.

    python bench/quickstart.py
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TEST_EPISODES, TEST_SEED = 40, 1000


def _timed(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - start


def measure() -> list[tuple[str, str]]:
    """Rows of (measurement, value) from one quickstart fit and test in a temporary folder."""
    with tempfile.TemporaryDirectory() as root:
        fit = _timed([sys.executable, "-m", "dagger_lightning", "fit", "--config", "configs/quickstart.yaml",
                      "--trainer.default_root_dir", root, "--trainer.enable_progress_bar", "false"])  # fmt: skip
        out = Path(root) / "evaluation.json"
        test = _timed([sys.executable, "-m", "dagger_lightning", "evaluate", "--ckpt_path",
                       str(Path(root) / "checkpoints" / "policy.json"), "--episodes", str(TEST_EPISODES),
                       "--seed", str(TEST_SEED), "--no_progress", "--output", str(out)])  # fmt: skip
        history = json.loads((Path(root) / "history.json").read_text())
        result = json.loads(out.read_text())
    t = history["timings"]
    episodes = result["episodes"]
    laps = sum(e["lap_finished"] for e in episodes)
    under = sum(e["return"] < 700 for e in episodes)
    return [
        ("quickstart fit + test wall time (make run)",
         f"{(fit + test) / 60:.1f} min (fit {fit / 60:.1f}, test {test / 60:.1f})"),
        ("quickstart rollouts / validation rollouts", f"{t['rollout_s']:.0f} s / {t['validation_s']:.0f} s"),
        (f"quickstart {' + '.join(Path(p).name for p in result['checkpoints'])} on {TEST_EPISODES} test seeds",
         f"{result['mean_return']:.1f} +- {result['std_return']:.1f} (min {result['min_return']:.1f}, "
         f"{laps}/{len(episodes)} laps, {under} under 700)"),
    ]  # fmt: skip


if __name__ == "__main__":
    for key, value in measure():
        print(f"{key:<45}  {value}")

"""Wall time of the README's main job (`fit --config configs/quickstart.yaml`), ~15 min here.

python bench/quickstart.py
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def measure() -> list[tuple[str, str]]:
    """Rows of (measurement, value) from one quickstart fit in a temporary folder."""
    with tempfile.TemporaryDirectory() as root:
        command = [sys.executable, "-m", "dagger_lightning", "fit", "--config", "configs/quickstart.yaml",
                   "--trainer.default_root_dir", root, "--trainer.enable_progress_bar", "false"]  # fmt: skip
        start = time.perf_counter()
        subprocess.run(command, check=True, capture_output=True)
        wall = time.perf_counter() - start
        history = json.loads((Path(root) / "history.json").read_text())
    t = history["timings"]
    best = max(r["return_mean"] for r in history["rounds"])
    return [
        ("quickstart fit wall time", f"{wall / 60:.1f} min"),
        ("quickstart rollouts / validation rollouts", f"{t['rollout_s']:.0f} s / {t['validation_s']:.0f} s"),
        ("quickstart best validation return", f"{best:.1f}"),
    ]


if __name__ == "__main__":
    for key, value in measure():
        print(f"{key:<45}  {value}")

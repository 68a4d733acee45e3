"""Two-process DDP on CPU (gloo): each rank rolls out its own seeds and writes its own shards."""

import subprocess
import sys

from dagger_lightning.data import AggregateStore
from dagger_lightning.seeds import training_seeds


def test_two_rank_round(tmp_path):
    cmd = [
        sys.executable, "-m", "dagger_lightning", "fit", "--config", "configs/quickstart.yaml",
        "--trainer.default_root_dir", str(tmp_path),
        "--trainer.accelerator", "cpu", "--trainer.devices", "2", "--trainer.strategy", "ddp",
        "--trainer.logger", "false", "--trainer.enable_progress_bar", "false",
        "--dagger.rounds", "1", "--dagger.validate_from", "0", "--dagger.epochs_per_round", "1",
        "--dagger.episodes_per_round", "2",
        "--dagger.max_episode_steps", "60", "--dagger.validation_episodes", "1", "--dagger.num_envs", "1",
        "--data.val_every", "2",
    ]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    store = AggregateStore(tmp_path / "data")
    shards = store.shards()
    assert sorted(s["rank"] for s in shards) == [0, 0, 1, 1]  # one shard per episode, two per rank
    assert all(s["rows"] == 60 for s in shards)
    episodes = {int(e) for _, meta in store.open() for e in set(meta["seed"].tolist())}
    assert episodes == set(training_seeds(0, 0, 0, 2)) | set(training_seeds(0, 0, 1, 2))
    assert (tmp_path / "checkpoints" / "best.ckpt").is_file()

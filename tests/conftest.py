import os

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one worker per core: each takes one thread (its subprocesses inherit it), so
    # two OpenMP teams never spin against each other on the same cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")

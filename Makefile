# dagger_lightning: `make run` (the quickstart DAgger run) and `make test` set themselves up.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# CPU build of PyTorch; an unpinned torch would pull a multi-GB CUDA build.
TORCH := torch==2.13.0
export SDL_VIDEODRIVER := dummy
export WANDB_MODE ?= offline

.PHONY: install run test test-slow lint format bench paper paper-quick clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e ".[dev,minari]"
	touch $(STAMP)

# The README's expected range of the quickstart's test mean (see the README for where it comes from).
QUICKSTART_EXPECTED := 870-930

# A second `make run` continues (or, finished, re-evaluates) the first instead of refusing its folder.
QUICKSTART_RESUME = $(if $(wildcard runs/quickstart/checkpoints/last.ckpt),--ckpt_path last,)

run: install
	$(PY) -m dagger_lightning fit --config configs/quickstart.yaml $(QUICKSTART_RESUME)
	$(PY) -m dagger_lightning evaluate --ckpt_path runs/quickstart/checkpoints/policy.json \
		--episodes 40 --seed 1000 --output runs/quickstart/evaluation.json
	$(PY) -m dagger_lightning.closing runs/quickstart --expected $(QUICKSTART_EXPECTED)

# The suite runs one worker per core (a test file stays on one worker, so its fixtures are built
# once) and ends with its 15 slowest tests, so a slow one shows (the guide is ~10 minutes on 2 cores).
TEST_WORKERS ?= $(shell nproc 2>/dev/null || echo 1)
test: install
	$(PY) -m pytest -q --durations=15 -n $(TEST_WORKERS) --dist loadfile

test-slow: install
	$(PY) -m pytest -q -m slow

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: install
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

# One table from one run; `make bench BENCH_FLAGS="--quickstart --compile --race"` adds the slow figures.
bench: install
	$(PY) bench/all.py $(BENCH_FLAGS)

# The paper's experiments and report: `make paper` is the paper's protocol (a GPU),
# `make paper-quick` the scaled one (~1 h on 2 CPU cores).
paper: install
	$(PY) -m dagger_lightning sweep --output runs/paper

paper-quick: install
	$(PY) -m dagger_lightning sweep --quick --output runs/paper-quick

clean:
	rm -rf runs .pytest_cache

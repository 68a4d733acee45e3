# dagger_lightning: `make run` (the quickstart DAgger run) and `make test` set themselves up.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# CPU build of PyTorch; an unpinned torch would pull a multi-GB CUDA build.
TORCH := torch==2.13.0
export SDL_VIDEODRIVER := dummy
export WANDB_MODE ?= offline

.PHONY: install run test test-slow lint format bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q $(TORCH)
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

run: install
	$(PY) -m dagger_lightning fit --config configs/quickstart.yaml
	$(PY) -m dagger_lightning evaluate --ckpt_path runs/quickstart/checkpoints/best.ckpt \
		--episodes 20 --seed 1000 --num_envs 2 --output runs/quickstart/evaluation.json

test: install
	$(PY) -m pytest -q

test-slow: install
	$(PY) -m pytest -q -m slow

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: install
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

bench: install
	$(PY) bench/envs.py
	$(PY) bench/models.py
	$(PY) bench/rollouts.py

clean:
	rm -rf runs .pytest_cache

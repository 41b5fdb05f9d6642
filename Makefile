# Two commands set a fresh machine up and use it: `make repro` (the main job) and `make test`.
PY      := .venv/bin/python
PIP     := .venv/bin/pip
STAMP   := .venv/.installed
export MUJOCO_GL ?= egl
# dvc.yaml's commands call `python`: the project's venv must come first on PATH.
export PATH := $(CURDIR)/.venv/bin:$(PATH)

.PHONY: repro study test lint ui bench clean-venv

# The venv is rebuilt when pyproject.toml changes. torch goes first and alone: asked for
# by its exact version, pip takes the CPU wheel on this machine instead of a multi-GB CUDA build.
# The `export` extra is LeRobot's dataset reader, which tests/test_export.py reads an export with.
$(STAMP): pyproject.toml
	test -x $(PY) || python3.11 -m venv .venv || python3 -m venv .venv
	$(PIP) install -q --upgrade pip
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[dev,export]'
	touch $(STAMP)

repro: $(STAMP)          ## run the main job: dvc repro on the committed params.yaml
	.venv/bin/dvc repro

study: $(STAMP)          ## run a study: make study NAME=table (conf/NAME.yaml -> studies/NAME/)
	@test -n "$(NAME)" || (echo "usage: make study NAME=<preset in conf/>" >&2; exit 2)
	.venv/bin/hactvq study run $(NAME)

test: $(STAMP)           ## run the test suite: a worker per core, whole files (tests/conftest.py)
	$(PY) -m pytest -q -n auto --dist loadfile --no-loadscope-reorder --durations=15

lint: $(STAMP)
	.venv/bin/ruff check src stages tests scripts
	.venv/bin/ruff format --check src stages tests scripts
	.venv/bin/mypy

PORT    ?= 5000
ui: $(STAMP)             ## browse the runs of this repository in MLflow: make ui [PORT=5001]
	.venv/bin/mlflow ui --backend-store-uri sqlite:///$(CURDIR)/mlflow.db --host 127.0.0.1 --port $(PORT)

bench: $(STAMP)
	.venv/bin/hactvq bench

clean-venv:
	rm -rf .venv

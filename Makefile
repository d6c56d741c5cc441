PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test,dask]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/radarslam demo

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check . && $(BIN)/mypy

bench: $(STAMP)
	$(BIN)/python benchmarks/sim.py
	$(BIN)/python benchmarks/frontend.py
	$(BIN)/python benchmarks/odometry.py
	$(BIN)/python benchmarks/landmarks.py
	$(BIN)/python benchmarks/backend.py
	$(BIN)/python benchmarks/slam.py
	$(BIN)/python benchmarks/dropout.py

clean:
	rm -rf $(VENV) radarslam-demo

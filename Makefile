# Quick start: `make run` processes the bundled example study; `make test` runs the test suite.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP_RUN := $(VENV)/.installed-run
STAMP_TEST := $(VENV)/.installed-test

.PHONY: run test lint bench example clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP_RUN): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e .
	touch $@

$(STAMP_TEST): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $@ $(STAMP_RUN)

run: $(STAMP_RUN)
	$(BIN)/nmes run raw/example

# The public array API whose numpydoc docstrings ruff checks (ruff.toml; docs/architecture.md).
DOCSTRING_CHECKED := pipeline/signal.py pipeline/io pipeline/muscle/curves.py \
	pipeline/muscle/quadriceps.py pipeline/cycling/sync.py pipeline/cycling/kinetics.py

test: $(STAMP_TEST) lint
	$(BIN)/python -m pytest

# The layers (pyproject's import-linter contracts) and the docstrings.
lint: $(STAMP_TEST)
	$(BIN)/lint-imports
	$(BIN)/ruff check $(DOCSTRING_CHECKED)

bench: $(STAMP_RUN)
	$(BIN)/python benchmarks/bench_read.py

# Regenerate the bundled example study (see raw/example/README.md).
example: $(STAMP_RUN)
	rm -rf raw/example
	$(BIN)/nmes simulate raw/example --subjects 5 --seed 2026 --scale small

clean:
	rm -rf processed reports .pytest_cache

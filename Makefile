# Two set-up commands on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install lint test test-fast demo bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Re-install only when the dependencies (pyproject.toml: ranges) or their pins (constraints.txt) change.
$(STAMP): pyproject.toml constraints.txt | $(BIN)/python
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev,onnx]'
	touch $(STAMP)

install: $(STAMP)

# ruff (lint and format check) and mypy, configured in pyproject.toml; .ci/run runs it before the tests.
lint: $(STAMP)
	$(BIN)/python -m ruff check .
	$(BIN)/python -m ruff format --check .
	$(BIN)/python -m mypy

test: $(STAMP)
	$(BIN)/python -m pytest

# The tests not marked slow (pyproject.toml's markers): a few minutes on a 2-core machine.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

demo: $(STAMP)
	$(BIN)/python -m indoordepth.demo demo_out

bench: $(STAMP)
	$(BIN)/python benchmarks/prep_throughput.py

clean:
	rm -rf $(VENV) demo_out .pytest_cache .ruff_cache .mypy_cache

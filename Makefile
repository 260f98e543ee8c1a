# The project's environment lives in .venv; every target creates it if needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: setup derive test test-all paper bench lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

derive: setup
	$(PY) -m derive

test: setup
	$(PY) -m pytest -q

test-all: setup
	HYPOTHESIS_PROFILE=thorough $(PY) -m pytest -q -m 'slow or not slow'

paper: setup
	$(VENV)/bin/fivebar analyze --preset paper --out results/paper --overwrite
	@echo "run fivebar as $(VENV)/bin/fivebar, or after: source $(VENV)/bin/activate"

# The benchmarks also need the `bench` extra (pyfuzzy-toolbox), installed once beside the dev one.
BENCH_STAMP := $(VENV)/.installed-bench

$(BENCH_STAMP): $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[dev,bench]'
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(PY) -m bench

lint: setup
	$(VENV)/bin/ruff check derive uncertainty tests bench
	$(VENV)/bin/lint-imports --no-cache

clean:
	rm -rf $(VENV) results .pytest_cache

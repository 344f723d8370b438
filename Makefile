# Every target creates .venv on first use: torch 2.13.0 first (pinned, so that no other torch build is pulled in), then the package with its test, docs,
# cluster (Ray, for the benchmark runner's test), export (ONNX, for sb3_mvrl.export) and release (build, twine) extras.
VENV ?= .venv
PYTHON := $(VENV)/bin/python
SEED ?= 1
# Extra sphinx-build options, e.g. SPHINXOPTS="-W --keep-going" as in CI
SPHINXOPTS ?=

.PHONY: setup train test lint format docs wheel-smoke

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	test -x $(PYTHON) || python3 -m venv $(VENV)
	$(PYTHON) -m pip install --quiet --upgrade pip
	$(PYTHON) -m pip install --quiet torch==2.13.0
	$(PYTHON) -m pip install --quiet -e ".[tests,docs,cluster,export,release]"
	touch $@

# Trains MVRL on PendulumNoVel-v1 (30k steps, the quick suite's job) and prints its final evaluation returns
train: setup
	$(PYTHON) benchmarks/run.py quick --only mvrl --seeds $(SEED) --results logs/results

test: setup
	$(PYTHON) -m pytest tests -q

# The documentation site, into docs/_build/html (open docs/_build/html/index.html)
docs: setup
	$(VENV)/bin/sphinx-build $(SPHINXOPTS) -b html docs docs/_build/html

lint: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: setup
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

# Builds the sdist and the wheel, checks them with twine, and runs the quick start and a short RL Zoo training from the
# wheel installed in a fresh venv (.ci/wheel_smoke)
wheel-smoke: setup
	PYTHON=$(abspath $(PYTHON)) bash .ci/wheel_smoke

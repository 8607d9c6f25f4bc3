# hsc-cosim: `make run` and `make test` work on a fresh machine (install builds .venv).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SCENARIO ?= scenarios/ring.yaml
SEED ?= 1

.PHONY: install run test lint bench net clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

run: install
	$(BIN)/hsc-cosim run $(SCENARIO) --condition idm --seed $(SEED) --out results/ring-idm-$(SEED)
	$(BIN)/hsc-cosim run $(SCENARIO) --condition automated --seed $(SEED) --out results/ring-automated-$(SEED)
	$(BIN)/python -m analysis.summary results/ring-idm-$(SEED) results/ring-automated-$(SEED)

test: install
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: install
	$(BIN)/python benchmarks/overhead.py

net: install
	$(BIN)/hsc-cosim net ring --radius 42 --lanes 1 --out sumo_net

clean:
	rm -rf $(VENV) results .pytest_cache .ruff_cache

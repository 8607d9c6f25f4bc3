# hsc-cosim: `make run` and `make test` work on a fresh machine (install builds .venv).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SCENARIO ?= scenarios/ring.yaml
SEED ?= 1

.PHONY: install run paper-table test lint bench net clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

PARTICIPANT ?= 1
CONDS := idm manual haptic automated

run: install
	for c in $(CONDS); do \
	  $(BIN)/hsc-cosim run $(SCENARIO) --condition $$c --seed $(SEED) --participant $(PARTICIPANT) \
	    --out results/ring-$$c-p$(PARTICIPANT)-$(SEED) > /dev/null || exit 1; done
	$(BIN)/python -m analysis.summary $(foreach c,$(CONDS),results/ring-$(c)-p$(PARTICIPANT)-$(SEED))

paper-table: install
	$(BIN)/python docs/paper_table.py --participants 24 --population-seed 1
	$(BIN)/python docs/paper_table.py --participants 24 --population-seed 2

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

# mkdata developer entry points. Each target creates .venv when it is missing.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_OUT ?= demo-output

.PHONY: demo test bench layout clean-venv

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev,ray]"
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m mkdata.demo --out $(DEMO_OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q -ra

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py --out bench-results

# Regenerate the committed UV layout data file (needs only the installed wheel and dependencies).
layout: $(STAMP)
	$(BIN)/python scripts/make_uv_layout.py --out mkdata/uv/data/mp468-v1.npz

clean-venv:
	rm -rf $(VENV)

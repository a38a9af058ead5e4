# mkdata developer entry points. Each target creates .venv when it is missing.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_OUT ?= demo-output

.PHONY: demo test bench eval layout clean-venv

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

# Quality figures of the README (synthetic ground truth; Table 1 protocol on ../shared/data)
eval: $(STAMP)
	$(BIN)/python benchmarks/eval_synthetic.py --pipeline preview --out bench-results/eval_synthetic_preview.json
	$(BIN)/python benchmarks/eval_table1.py --pipeline preview --out bench-results/table1_preview.json
	$(BIN)/python benchmarks/eval_table1.py --pipeline eg2023 --limit 12 --out bench-results/table1_eg2023.json
	$(BIN)/python benchmarks/eval_false_makeup.py --out bench-results/false_makeup_prior.json

# Regenerate the committed UV layout data file (needs only the installed wheel and dependencies).
layout: $(STAMP)
	$(BIN)/python scripts/make_uv_layout.py --out mkdata/uv/data/mp468-v1.npz

clean-venv:
	rm -rf $(VENV)

PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench bench-full bench-scale bench-peers lint format clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m czo.demo --out demo_out

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow and not real_data"

bench: $(STAMP)
	$(BIN)/python -m czo.evaluation.suite --out bench_out

bench-full: $(STAMP)
	$(BIN)/python -m czo.evaluation.suite --out bench_out --full

bench-scale: $(STAMP)
	$(BIN)/python bench/bench_scale.py --out bench_out

# pyFM 1.3.1 for the side-by-side benchmark, in its own environment (never in czo's .venv,
# never needed by `make test`); PEERS_VENV=DIR reuses another one.
PEERS_VENV ?= bench_out/peers_venv

$(PEERS_VENV)/.installed:
	test -x $(PEERS_VENV)/bin/python || $(PY) -m venv $(PEERS_VENV)
	$(PEERS_VENV)/bin/python -m pip install -q pyfmaps==1.3.1
	touch $@

bench-peers: $(STAMP) $(PEERS_VENV)/.installed
	$(BIN)/python bench/peers.py --out bench_out --pyfm-python $(PEERS_VENV)/bin/python

lint: $(STAMP)
	$(BIN)/ruff check czo tests bench
	$(BIN)/ruff format --check czo tests bench

format: $(STAMP)
	$(BIN)/ruff format czo tests
	$(BIN)/ruff check --fix czo tests

clean:
	rm -rf $(VENV) demo_out bench_out .pytest_cache

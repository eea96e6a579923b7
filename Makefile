PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench bench-full bench-scale lint format clean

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

lint: $(STAMP)
	$(BIN)/ruff check czo tests bench
	$(BIN)/ruff format --check czo tests bench

format: $(STAMP)
	$(BIN)/ruff format czo tests
	$(BIN)/ruff check --fix czo tests

clean:
	rm -rf $(VENV) demo_out bench_out .pytest_cache

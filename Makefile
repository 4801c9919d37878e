# Two commands on a fresh machine: `make demo` (set up, reproduce the paper) and `make test`.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: setup demo test lint bench notebooks clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet uv  # uv resolves and installs in parallel: 41 s, not 197 s
	# --compile-bytecode: with PYTHONDONTWRITEBYTECODE set (as on this project's machines)
	# no import writes a .pyc, so every process (test workers, notebook kernels, CLI
	# subprocesses) compiled jax, scipy and matplotlib from source: 5 s each (docs/performance.md)
	$(BIN)/python -m uv pip install --quiet --compile-bytecode --python $(BIN)/python -e '.[dev]' \
	  || $(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)  ## create .venv and install the package with its dev extra

demo: $(STAMP)  ## the paper's four scenarios: figures, metrics and table in out/reproduce
	$(BIN)/agriuav reproduce --out out/reproduce --force

test: $(STAMP)  ## the test suite (what CI runs)
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup --no-loadscope-reorder --durations=25

lint: $(STAMP)  ## ruff, and the import contract of pyproject.toml (lint-imports)
	$(BIN)/ruff check agriuav_jax tests benchmarks notebooks
	$(BIN)/ruff format --check agriuav_jax tests benchmarks notebooks
	$(BIN)/lint-imports

bench: $(STAMP)  ## throughput figures into docs/performance.md
	$(BIN)/python benchmarks/throughput.py

notebooks: $(STAMP)  ## re-execute the notebooks in place, full horizon, saving outputs
	$(BIN)/python notebooks/run_notebooks.py --save

clean:
	rm -rf out .pytest_cache

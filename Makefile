# The two entry points of the README: `make train` (the main job) and `make test`. Each creates the virtual
# environment in .venv on first use (Python >= 3.12, found by scripts/find_python.sh unless PYTHON is given).
PYTHON ?= $(shell scripts/find_python.sh)
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: train test bench clean

$(STAMP): pyproject.toml
	@test -n "$(PYTHON)" || (echo "error: no Python >= 3.12 found" >&2; exit 1)
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --upgrade pip
	$(VENV)/bin/pip install -e ".[test]"
	touch $(STAMP)

train: $(STAMP)
	$(VENV)/bin/python -m gatac_jax.train

# Two worker processes, each taking whole test files (so that a module's compiled programs stay shared by its
# tests). One process kept 1.2 of CI's 2 cores busy (73 min on a fresh clone); two kept 1.7 (50 min,
# docs/benchmarks.md, "Test suite").
test: $(STAMP)
	$(VENV)/bin/python -m pytest -n 2 --dist loadfile

bench: $(STAMP)
	$(VENV)/bin/python -m gatac_jax.bench env --batch 16,64,256

clean:
	rm -rf $(VENV)

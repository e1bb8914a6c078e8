# Every target that .ci/run uses lives here; CI runs `make test` and nothing else.
SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := test

PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
ARGS ?=
BENCHMARKS := $(sort $(basename $(notdir $(filter-out benchmarks/_%,$(wildcard benchmarks/[a-z]*.py)))))

.PHONY: install bytecode run test lint format typecheck bench clean

# The stamp is rebuilt whenever pyproject.toml changes, so dependency edits reach the venv.
# uv (from the registry, into the venv) installs the same packages as pip, downloading and
# unpacking them side by side: 14-16 s for the fresh venv against pip's 30 s with a warm pip
# cache (2026-12-25); with the system's certificates (--native-tls), as pip is given them.
# Where uv cannot be had or fails, pip does it. Both leave the bytecode to compileall, which
# compiles on every core (33-38 s with pip's own compilation, 27-28 s so).
$(STAMP): pyproject.toml
	@test -n "$(PYTHON)" || { echo "error: neither python3.11 nor python3 found" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)
	if $(BIN)/pip install -q uv && $(BIN)/uv pip install -q --native-tls \
			--python $(BIN)/python -e '.[dev]'; then :; else \
		echo "uv unavailable or failed: installing with pip" >&2; \
		$(BIN)/pip install -q --no-compile -e '.[dev]'; fi
	$(BIN)/python -m compileall -q -j 0 $(VENV)/lib >/dev/null
	@touch $@

install: $(STAMP)

# The project's bytecode, where Python looks for it: an editable install leaves the sources
# uncompiled, and where PYTHONDONTWRITEBYTECODE is set (as on CI images) every fresh process
# compiled them again, 0.14 s of CPU a start (a suite starts hundreds). Up to date: a stat each.
bytecode: install
	@$(BIN)/python -m compileall -q -j 0 firmware_sim gcs_tools tests examples benchmarks >/dev/null

run: bytecode
	$(BIN)/firmware-sim $(ARGS)

test: bytecode
	$(MAKE) --no-print-directory lint
	$(MAKE) --no-print-directory typecheck
	$(BIN)/python -m pytest -n auto --dist loadfile

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: install
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

typecheck: install
	$(BIN)/mypy

bench: install
	@test -n "$(BENCHMARKS)" || echo "no benchmarks/*.py yet"
	@for name in $(BENCHMARKS); do echo "== benchmarks/$$name.py"; $(BIN)/python -m benchmarks.$$name; done

clean:
	rm -rf $(VENV) build dist *.egg-info .mypy_cache .ruff_cache .pytest_cache
	find . -path ./.git -prune -o \( -name __pycache__ -o -name '*.nbi' -o -name '*.nbc' \) \
		-print0 | xargs -0 rm -rf

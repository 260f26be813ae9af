# Radiant: `make demo` and `make test` each do all the set-up they need on a fresh machine.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
DEMO_OUT ?= out/demo

.PHONY: setup demo test lint native clean

# Reinstall only when the dependency list changes; a second `make test` skips this.
$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade uv
	$(BIN)/uv pip install --compile-bytecode --python $(BIN)/python -e '.[dev]'
	touch $@

include native.mk

# Byte-compile our own sources too: with PYTHONDONTWRITEBYTECODE set, every process would
# otherwise recompile them (and torch's) from source at each start.
setup: $(STAMP) native
	@$(BIN)/python -m compileall -q src

demo: setup
	$(BIN)/radiant demo --out $(DEMO_OUT)

# Lint, type-check and check the import layers first (seconds), then the suite; pytest's summary stays the last line.
test: setup
	$(BIN)/ruff check src tests
	$(BIN)/mypy
	$(BIN)/lint-imports
	$(BIN)/pytest -q

lint: setup
	$(BIN)/ruff check src tests
	$(BIN)/mypy
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) build src/radiant/render/_native/*.so

# Radiant: `make demo` and `make test` each do all the set-up they need on a fresh machine.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
DEMO_OUT ?= out/demo
# Every package at the exact version (and file hash) in the lock: two machines installing a
# month apart get the same environment. `make lock` updates it (see README, "Install").
LOCK := requirements.lock
# What builds radiant itself (pyproject's build-system.requires), pinned the same way.
BUILD_LOCK := build-constraints.txt
UV_VERSION := 0.13.15
COMPILE = $(BIN)/uv pip compile --python-version 3.11 --universal --generate-hashes --quiet
LOCK_CMD = $(COMPILE) pyproject.toml --extra dev -o $(LOCK) && \
	$(BIN)/python -c "import tomllib; print(*tomllib.load(open('pyproject.toml', 'rb'))['build-system']['requires'], sep='\n')" \
	| $(COMPILE) - -o $(BUILD_LOCK)

.PHONY: setup demo test lint native clean lock lock-upgrade

# Reinstall only when the lock or the project changes; a second `make test` skips this.
# sync makes the venv exactly the lock (it removes anything else); radiant itself goes on top,
# editable, with --no-deps so nothing outside the lock can come in through it.
$(STAMP): $(LOCK) $(BUILD_LOCK) pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q uv==$(UV_VERSION)
	$(BIN)/uv pip sync --compile-bytecode --python $(BIN)/python $(LOCK)
	$(BIN)/uv pip install --compile-bytecode --python $(BIN)/python --no-deps --build-constraints $(BUILD_LOCK) -e .
	touch $@

$(BIN)/uv:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q uv==$(UV_VERSION)

# After editing pyproject.toml's dependencies: re-resolve, keeping every pin that still fits.
lock: $(BIN)/uv
	$(LOCK_CMD)

# Move every package to the newest version pyproject.toml allows (then `make test`, and commit the lock).
lock-upgrade: $(BIN)/uv
	$(LOCK_CMD) --upgrade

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

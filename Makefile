# propanom: `make demo` runs the main job, `make test` runs the tests. Both set up .venv on
# first use (pinned packages, propanom_msgs built and installed, the project editable) and
# skip what is already done on later runs.

SHELL := /bin/bash
.SHELLFLAGS := -eo pipefail -c
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMPS := $(VENV)/.propanom
# The pip config of this machine lists local indexes that do not all exist; drop that noise.
PIP := $(BIN)/python -m pip --disable-pip-version-check -q
QUIET := 2> >(grep -v "is ignored: it is neither a file nor a directory" >&2)
MSG_SOURCES := $(wildcard src/propanom_msgs/msg/*.msg) src/propanom_msgs/CMakeLists.txt \
	src/propanom_msgs/package.xml src/propanom_msgs/pyproject.toml

.PHONY: install browser demo test lint format bench constraints clean

install: $(STAMPS)/msgs browser

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Pinned dependencies and the three Python packages, editable.
$(STAMPS)/project: pyproject.toml constraints.txt | $(BIN)/python
	$(PIP) install -c constraints.txt -e ".[test]" $(QUIET)
	@mkdir -p $(STAMPS) && touch $@

# The rosidl interface package, built with CMake through scikit-build-core into the venv.
$(STAMPS)/msgs: $(MSG_SOURCES) $(STAMPS)/project
	$(PIP) install -c constraints.txt ./src/propanom_msgs $(QUIET)
	@touch $@

# Debian's chromium and its driver: the web console's test drives the page in the real browser
# (tests/test_console.py). Skipped when both are there; root or password-less sudo installs.
browser:
	@if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then :; \
	elif [ "$$(id -u)" = 0 ] || sudo -n true 2>/dev/null; then \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive \
	    $$SUDO apt-get install -y -qq chromium chromium-driver >/dev/null; \
	else echo "make: no root to apt-get install chromium chromium-driver: the browser test will skip" >&2; fi

demo: install
	$(BIN)/propanom-demo

test: install
	$(BIN)/ruff check src tests bench
	$(BIN)/python -m pytest

lint: install
	$(BIN)/ruff check src tests bench
	$(BIN)/ruff format --check src tests bench

format: install
	$(BIN)/ruff format src tests bench
	$(BIN)/ruff check --fix src tests bench

# Every benchmark in quick mode, one table with its baselines; also written to docs/benchmarks.md.
bench: install
	$(BIN)/python bench/run.py --quick --write docs/benchmarks.md

# Re-pin after changing dependencies in pyproject.toml.
constraints: install
	{ head -n 2 constraints.txt; $(BIN)/python -m pip freeze --exclude-editable 2>/dev/null \
	  | grep -v -E "^propanom" | grep -v " @ " | sed 's/^torch==2.13.0+cpu$$/torch==2.13.0/'; } \
	  > constraints.txt.new && mv constraints.txt.new constraints.txt

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache .ruff_cache

# hairbooth: set-up, demo and tests on a fresh Debian 12 machine (run as root, or with sudo available).
# Every target bootstraps what it needs and skips what is already there.

SHELL := /bin/bash
.SHELLFLAGS := -euo pipefail -c
.DEFAULT_GOAL := help

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMPS := .make
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
DEMO_OUT ?= out/demo

.PHONY: help setup blender demo test test-fast lint bench clean

help:
	@echo "make demo   - set up, then run the main job (prints where its outputs are)"
	@echo "make test   - set up, then lint, type check, layering check and the whole test suite"
	@echo "make test-fast / lint / bench / clean / blender (Blender as a module, for the groom import tests)"

# Debian packages: listed in packages-apt.txt; apt-get runs only when one is missing.
$(STAMPS)/apt: packages-apt.txt
	@mkdir -p $(STAMPS)
	@missing=$$(for p in $$(grep -v '^#' packages-apt.txt); do \
	    dpkg-query -W -f='$${Status}\n' "$$p" 2>/dev/null | grep -q 'install ok installed' || echo "$$p"; done); \
	if [ -n "$$missing" ]; then \
	    echo "installing Debian packages:" $$missing; \
	    $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get update -qq; \
	    $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
	fi
	@touch $@

# The virtual environment with pinned versions (requirements.lock) and the project in editable mode.
$(STAMPS)/venv: $(STAMPS)/apt requirements.lock pyproject.toml
	@[ -x $(BIN)/python ] || $(PYTHON) -m venv $(VENV)
	@$(BIN)/python -m pip install -q --disable-pip-version-check -r requirements.lock
	@$(BIN)/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	@touch $@

# The web pages' JavaScript: three.js (and esbuild) from the npm registry, bundled into ui/web/static/dist
# at build time so the booth serves every asset itself (it has no internet).
WEB := ui/web
$(STAMPS)/web: $(STAMPS)/apt $(WEB)/package.json $(WEB)/package-lock.json $(wildcard $(WEB)/src/*.js)
	@command -v npm >/dev/null || $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends nodejs npm
	@cd $(WEB) && npm ci --no-audit --no-fund --loglevel=error
	@cd $(WEB) && ./node_modules/.bin/esbuild src/booth.js src/console.js --bundle --format=esm --minify \
	    --outdir=static/dist --log-level=warning
	@touch $@

setup: $(STAMPS)/venv $(STAMPS)/web

# Blender as a Python module (bpy, ~1 GB installed) in its own environment, for the tests that import our
# USD and Alembic grooms in Blender (tests/blender); never part of the runtime install.
BLENDER_VENV := .venv-blender
$(STAMPS)/blender: $(STAMPS)/apt requirements-blender.txt
	@mkdir -p $(STAMPS)
	@[ -x $(BLENDER_VENV)/bin/python ] || $(PYTHON) -m venv $(BLENDER_VENV)
	@$(BLENDER_VENV)/bin/python -m pip install -q --disable-pip-version-check -r requirements-blender.txt
	@touch $@

blender: $(STAMPS)/blender

demo: setup
	$(BIN)/hairbooth demo --out $(DEMO_OUT)

lint: setup
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/lint-imports

test: lint $(STAMPS)/blender
	$(BIN)/python -m pytest -q

test-fast: lint $(STAMPS)/blender
	$(BIN)/python -m pytest -q -m "not slow"

bench: setup
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b; done

clean:
	rm -rf $(STAMPS) out .pytest_cache .ruff_cache .mypy_cache

# patchpose: two commands do all the set-up on a fresh machine.
#   make run   installs the service (no torch) and serves models/ on port 8000
#   make test  installs everything the tests need (apt packages too, when root) and runs lint, types, tests
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
HOST ?= 0.0.0.0
PORT ?= 8000
MODELS ?= models
# Headless EGL rendering on Mesa (llvmpipe on the CPU) for the data engine.
APT_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgles2

.PHONY: run test lint typecheck pytest system-deps clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

$(VENV)/.service-installed: pyproject.toml constraints.txt | $(BIN)/python
	$(BIN)/pip install --quiet -c constraints.txt -e .
	touch $@

$(VENV)/.dev-installed: pyproject.toml constraints.txt | $(BIN)/python
	$(BIN)/pip install --quiet -c constraints.txt -e '.[train,dev]'
	touch $@ $(VENV)/.service-installed

system-deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	  else echo "missing apt packages:$$missing (run as root or install them)"; exit 1; fi; \
	fi

run: $(VENV)/.service-installed
	$(BIN)/patchpose serve --host $(HOST) --port $(PORT) --models $(MODELS)

lint: $(VENV)/.dev-installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(VENV)/.dev-installed
	$(BIN)/mypy

pytest: system-deps $(VENV)/.dev-installed
	$(BIN)/pytest

test: system-deps $(VENV)/.dev-installed lint typecheck pytest

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache

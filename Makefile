# The two commands a new user needs: `make run` and `make test`. Everything else is set up from
# the project's own files (pyproject.toml pins every Python dependency).
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SCENE ?=

.PHONY: run test lint format setup sysdeps chromium clean

setup: $(STAMP)

# System libraries: open3d and pyrealsense2 need libusb-1.0.
sysdeps:
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then \
		echo "installing libusb-1.0-0 (needed by open3d and pyrealsense2)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0; \
	fi

$(STAMP): pyproject.toml | sysdeps
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	@touch $(STAMP)

# Headless Chromium for the operator-page browser test (tests/server/test_server_browser.py).
chromium:
	@if [ ! -x /usr/bin/chromium ]; then \
		echo "installing chromium (for the browser test)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; \
	fi

# The workstation on the default scene (or SCENE=<name>): operator page, API and 3-D view.
run: setup
	$(BIN)/pnp serve $(if $(SCENE),--scene $(SCENE),)

test: setup chromium
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest -q

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: setup
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

clean:
	rm -rf $(VENV) .cache .pytest_cache .ruff_cache

# Arborist: the two set-up commands are `make demo` and `make test`; each creates or updates .venv.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test lint typecheck pytest setup setup-dev clean

setup:
	bash scripts/bootstrap.sh

setup-dev:
	bash scripts/bootstrap.sh --test

demo: setup
	$(VENV)/bin/arborist demo

lint: setup-dev
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: setup-dev
	$(VENV)/bin/mypy

pytest: setup-dev
	$(PY) -m pytest

test: lint typecheck pytest

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

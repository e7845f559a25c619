# Arborist: the two set-up commands are `make demo` and `make test`; each creates or updates .venv.
VENV ?= .venv
PY := $(VENV)/bin/python

.PHONY: demo test test-postgres lint typecheck pytest setup setup-dev clean bench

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

# The whole suite against a throw-away PostgreSQL server that scripts/pg_throwaway.py installs (Debian's
# postgresql package, when missing), starts on a free port and removes afterwards. For a server you
# already have: ARBORIST_DATABASE_URL=postgresql://user@host:port/db make test (one database per test).
test-postgres: setup-dev
	$(PY) scripts/pg_throwaway.py -- $(MAKE) test

# The benchmarks' comparators (the `bench` extra: dbscan, filterpy, ...), then the clustering benchmark.
bench: setup-dev
	$(PY) -m pip install -q -e '.[bench]'
	$(PY) -m benchmarks.clustering

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache

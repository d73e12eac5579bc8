# The two commands of the README: `make demo` (set up and run the main job) and `make test`
# (set up and pass the tests). Both set up first; setup is idempotent and quick when done.
VENV := .venv
PYTEST_WORKERS ?= 2

.PHONY: setup demo test mutate bench lint clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(VENV)/bin/compenv demo --out results/demo

test: setup
	$(VENV)/bin/python -m pytest -n $(PYTEST_WORKERS) -q

# mutation testing of the core modules against a fast test subset (docs/mutation.md)
mutate: setup
	@bash scripts/mutate.sh

bench: setup
	$(VENV)/bin/python benchmarks/env_throughput.py

lint: setup
	$(VENV)/bin/ruff check compenv agents tests benchmarks

clean:
	rm -rf results .pytest_cache

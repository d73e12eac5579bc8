# The two commands of the README: `make demo` (set up and run the main job) and `make test`
# (set up and pass the tests). Both set up first; setup is idempotent and quick when done.
VENV := .venv
PYTEST_WORKERS ?= 2

.PHONY: setup demo test test-quick mutate bench lint lock simulate-cpus clean

setup:
	@bash scripts/setup.sh

# the agent part of the demo: WM3C learns CompSynth's control task with bound actions (24 tasks at
# once, a few CPU minutes), drawn against random, the best constant actions and the planner
DEMO_ENV := --env process_seed=5 --env "process_config={action_strength: 2.0, action_binding: 0.8}"

demo: setup
	$(VENV)/bin/compenv demo --out results/demo
	rm -rf results/demo/wm3c results/demo/references
	$(VENV)/bin/compenv references --split synthetic --episodes 5 --seed 0 $(DEMO_ENV) --out results/demo/references
	$(VENV)/bin/wm3c train --split synthetic --preset control --steps 6000 --set eval_every=2000 $(DEMO_ENV) \
		--out results/demo/wm3c
	$(VENV)/bin/wm3c plot results/demo/wm3c --references results/demo/references --out results/demo/wm3c/curves.png

test: setup
	$(VENV)/bin/python -m pytest -n $(PYTEST_WORKERS) --dist loadgroup -q

# the edit loop: every test but those marked slow (a training run, an experiment; pyproject.toml)
test-quick: setup
	$(VENV)/bin/python -m pytest -n $(PYTEST_WORKERS) --dist loadgroup -q -m "not slow"

# mutation testing of the core modules against a fast test subset (docs/mutation.md)
mutate: setup
	@bash scripts/mutate.sh

bench: setup
	$(VENV)/bin/python benchmarks/env_throughput.py

lint: setup
	$(VENV)/bin/ruff check compenv agents tests benchmarks

# refresh requirements/lock-cpu.txt from a fresh environment (scripts/lock.sh; docs/suite.md)
lock:
	@bash scripts/lock.sh

# the known-answer and statistics tests under other BLAS and ATen kernels (scripts/simulate_cpus.sh)
simulate-cpus: setup
	@bash scripts/simulate_cpus.sh

clean:
	rm -rf results .pytest_cache

# The two commands a new user needs (see README):
#   make demo   set up .venv/ and replay a sample bag through deblur_node with the shipped model -> out/
#   make test   set up .venv/, lint (ruff check, ruff format --check) and run the test suite
# Both are idempotent: set-up is skipped when nothing it depends on changed.
SHELL := /bin/bash
RUN := tools/run.sh .venv/bin/python
PYTEST_ARGS ?=

.PHONY: setup demo test bench lint clean

setup:
	@bash tools/setup_env.sh

demo: setup
	@$(RUN) -m deblursr_ros.tools.demo --out out

# Lint first: a finding fails the build before the (minutes long) test suite runs.
test: setup lint
	@$(RUN) -m pytest test $(PYTEST_ARGS)

bench: setup
	@$(RUN) bench/run_all.py

lint: setup
	@.venv/bin/python -m ruff check .
	@.venv/bin/python -m ruff format --check .

clean:
	rm -rf out build install log .pytest_cache

# Two commands from a fresh clone: `make demo` and `make test`. Both do all the set-up.
# `make quick` is the development tier: every test not marked slow.
.PHONY: setup demo test quick lint

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/probeless demo --out out/demo

test: setup
	.venv/bin/python -m pytest -q tests

quick: setup
	.venv/bin/python -m pytest -q -m "not slow" tests

lint: setup
	.venv/bin/ruff check core app tests benchmarks

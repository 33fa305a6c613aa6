# Two commands from a fresh clone: `make demo` and `make test`. Both do all the set-up.
.PHONY: setup demo test lint bench

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/probeless demo --out out/demo

test: setup
	.venv/bin/python -m pytest -q tests

lint: setup
	.venv/bin/ruff check core app tests benchmarks

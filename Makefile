# The two commands of the README: `make demo` and `make test`. Both set up what is missing first.
.PHONY: setup demo test bench
setup:
	bash scripts/setup.sh
demo: setup
	.venv/bin/structvpr demo --out out/demo
test:
	bash scripts/setup.sh test
	.venv/bin/python -m pytest -n 2 tests

# The two commands of the README: `make demo` and `make test`. Both set up what is missing first.
.PHONY: setup demo test lint bench
setup:
	bash scripts/setup.sh
demo: setup
	.venv/bin/structvpr demo --out out/demo
test:
	bash scripts/setup.sh test
	.venv/bin/python -m pytest -n 2 tests
# ruff's lint and format check (pyproject.toml [tool.ruff]); CI runs it before the tests
lint:
	bash scripts/setup.sh test
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .

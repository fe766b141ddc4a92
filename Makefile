# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Both run `make setup` first, which is idempotent (scripts/setup.sh).
VENV   := .venv
PY     := $(VENV)/bin/python
OUT    ?= out/demo
PYTEST_ARGS ?=

.PHONY: setup demo test test-all docs bench clean

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) workflows/elastic_cylinder.py --quick --out $(OUT)

# `make test`: the suite without the slow tests, in TEST_WORKERS processes (pytest-xdist; one
# test file per process at a time, so module fixtures such as prepared YADE cells are made
# once); the 15 slowest tests are printed. `make test TEST_WORKERS=0` runs it in one process.
TEST_WORKERS ?= 2
test: setup
	$(PY) -m pytest -m "not slow" -n $(TEST_WORKERS) --dist loadfile --durations=15 $(PYTEST_ARGS)

test-all: setup
	$(PY) -m pytest --durations=15 $(PYTEST_ARGS)

# The tutorials' markdown from their literate scripts, and the API reference (pdoc) in out/docs/api.
docs: setup
	$(PY) scripts/literate.py workflows/tutorial_plate.py docs/tutorial.md
	$(PY) scripts/literate.py workflows/tutorial_cyclic.py docs/tutorial_cyclic.md
	$(PY) scripts/build_docs.py --out out/docs/api

clean:
	rm -rf out .pytest_cache

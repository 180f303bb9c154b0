# One command each for a fresh machine (see README "Quick start"):
#   make run   - make .venv, install the pinned environment, generate the synthetic
#                city and build + publish the default scenario to out/default/
#   make test  - make .venv, install, run the default test suite (not the slow marks)
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed

$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test]'
	touch $(STAMP)

.PHONY: install run test test-slow lint sf bench clean mutate
install: $(STAMP)

run: $(STAMP)
	$(BIN)/uavcover build scenarios/default.toml

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q --durations=25

lint: $(STAMP)
	$(BIN)/ruff check pipeline flows schemas tests benchmarks scripts notebooks
	$(BIN)/mypy

# mutation testing (docs/mutation.md): SCOPE=traffic|publish|planning, all three by default
# (planning last: it is being rewritten); long, not part of `make test` or CI
SCOPE ?= traffic publish planning
mutate: $(STAMP)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test,mutate]'
	for s in $(SCOPE); do $(BIN)/python scripts/mutate.py $$s || exit 1; done

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow -q

sf: $(STAMP)
	$(BIN)/uavcover build scenarios/san-francisco.toml

clean:
	rm -rf out data/synthetic .pytest_cache .mutate

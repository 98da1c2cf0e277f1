# swarmtrack: `make demo` runs the whole system locally, `make test` runs the tests.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PACKAGES := shared services/camera services/detector services/triangulator services/tracker services/api evaluation
# Evaluation peers whose declared requirements would break the environment (see the file).
NODEPS := evaluation/requirements-nodeps.txt

.PHONY: setup demo test test-fast bench clean

$(STAMP): $(addsuffix /pyproject.toml,$(PACKAGES)) requirements-dev.txt $(NODEPS)
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "swarmtrack needs Python 3.11+"'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip setuptools wheel
	$(BIN)/python -m pip install -q $(addprefix -e ,$(filter-out evaluation,$(PACKAGES))) -e 'evaluation[peers]' \
		-r requirements-dev.txt
	$(BIN)/python -m pip install -q --no-deps -r $(NODEPS)
	touch $@

setup: $(STAMP)

demo: setup
	$(BIN)/swarmtrack up

test: setup
	$(BIN)/python -m pytest

test-fast: setup
	$(BIN)/python -m pytest -m "not integration"

bench: setup
	$(BIN)/python benchmarks/bench_pipeline.py
	$(BIN)/python benchmarks/bench_tracker.py

clean:
	rm -rf $(VENV) .pytest_cache

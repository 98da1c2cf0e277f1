# swarmtrack: `make demo` runs the whole system locally, `make test` runs the tests.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
SERVICES := shared services/camera services/detector services/triangulator services/tracker services/fusion services/api cli
# Evaluation peers whose declared requirements would break the environment (see the file).
NODEPS := evaluation/requirements-nodeps.txt
RUNTIME_STAMP := $(VENV)/.installed-runtime
DEV_STAMP := $(VENV)/.installed-dev

TRAIN_VENV ?= .venv-train
TRAIN_STAMP := $(TRAIN_VENV)/.installed

.PHONY: setup setup-dev setup-train browser postgres interop demo test test-fast test-training lint docs bench results-speed clean

$(RUNTIME_STAMP): $(addsuffix /pyproject.toml,$(SERVICES))
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "swarmtrack needs Python 3.11+"'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip setuptools wheel
	$(BIN)/python -m pip install -q $(addprefix -e ,$(SERVICES))
	@echo "compiling the tracker's numba steps (once per machine)"
	$(BIN)/python -c "from swarmtrack_tracker.core import Tracker3D; Tracker3D()"
	touch $@

# Tests also need the evaluation package, its peers and the test tools, and the dashboard's
# browser tests Debian's Chromium (never a browser a tool downloads): installed here when it is
# missing and we are root; otherwise those tests skip and say so.
$(DEV_STAMP): $(RUNTIME_STAMP) evaluation/pyproject.toml requirements-dev.txt $(NODEPS) tests/interop/package-lock.json
	$(BIN)/python -m pip install -q -e 'evaluation[peers]' -r requirements-dev.txt
	$(BIN)/python -m pip install -q --no-deps -r $(NODEPS)
	@$(MAKE) --no-print-directory browser
	@$(MAKE) --no-print-directory postgres
	@$(MAKE) --no-print-directory interop
	touch $@

browser:
	@if command -v chromium >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing Debian's chromium for the dashboard's browser tests"; \
		export DEBIAN_FRONTEND=noninteractive; \
		{ apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium >/dev/null; } \
			|| echo "could not install chromium: the browser tests will skip"; \
	else \
		echo "chromium is missing and this is not root: the browser tests will skip (apt-get install -y chromium)"; \
	fi

# The history tests on PostgreSQL start a server of their own from Debian's binaries (initdb,
# pg_ctl; swarmtrack_shared.testing_postgres): installed here when missing and we are root, with no
# cluster of the package's own (nothing is started); otherwise those tests skip and say so.
postgres:
	@if ls /usr/lib/postgresql/*/bin/pg_ctl >/dev/null 2>&1 || command -v pg_ctl >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing Debian's postgresql for the history tests"; \
		export DEBIAN_FRONTEND=noninteractive; \
		mkdir -p /etc/postgresql-common; \
		[ -e /etc/postgresql-common/createcluster.conf ] || echo "create_main_cluster = false" > /etc/postgresql-common/createcluster.conf; \
		{ apt-get update -qq && apt-get install -y -qq --no-install-recommends -o Dpkg::Options::=--force-confold postgresql >/dev/null; } \
			|| echo "could not install postgresql: the PostgreSQL history tests will skip"; \
	else \
		echo "postgresql is missing and this is not root: its history tests will skip (apt-get install -y postgresql)"; \
	fi

# The viewer tests' independent clients and decoders (npm packages they run under node --test),
# exactly as tests/interop/package-lock.json pins them; without node those tests skip.
interop:
	@if command -v npm >/dev/null 2>&1; then cd tests/interop && npm ci --no-audit --no-fund --loglevel=error; \
	else echo "npm is missing: the node interop tests will skip"; fi

# Training only (PyTorch, pinned to the CPU wheel on this machine's disk); no service needs it.
# It uses the detector (decode, NMS) and the evaluation (the Halmstad label reader), and the
# evaluation runs every service, so all of them are installed here too.
$(TRAIN_STAMP): training/pyproject.toml evaluation/pyproject.toml $(addsuffix /pyproject.toml,$(SERVICES))
	$(PYTHON) -m venv $(TRAIN_VENV)
	$(TRAIN_VENV)/bin/python -m pip install -q --upgrade pip setuptools wheel
	$(TRAIN_VENV)/bin/python -m pip install -q $(addprefix -e ,$(SERVICES)) -e evaluation \
		-e 'training[synthetic]' pytest pytest-timeout
	touch $@

setup: $(RUNTIME_STAMP)

setup-train: $(TRAIN_STAMP)

setup-dev: $(DEV_STAMP)

demo: setup
	$(BIN)/swarmtrack up

test: setup-dev
	@$(MAKE) --no-print-directory browser  # in case chromium went away after set-up
	@$(MAKE) --no-print-directory postgres
	$(BIN)/python -m pytest --ignore=tests/training  # those need torch: make test-training

# The training pipeline's tests, in its own environment (they need torch).
test-training: setup-train
	$(TRAIN_VENV)/bin/python -m pytest tests/training -p no:cacheprovider

test-fast: setup-dev
	$(BIN)/python -m pytest --ignore=tests/training -m "not integration"

lint: setup-dev
	$(BIN)/ruff check .

# The docs site (mkdocs.yml, docs/) into site/, every warning an error; nothing is fetched.
docs: setup-dev
	$(BIN)/mkdocs build --strict

bench: setup-dev
	$(BIN)/python benchmarks/bench_pipeline.py
	$(BIN)/python benchmarks/bench_tracker.py

# The documents' speed, scale-out, recovery, host and soak figures, measured again and written
# (results/speed/*.json, results/{scaleout,recovery,hosts,soak}.json, then the tables): about
# 25 min, on a quiet machine; the hosts part needs root. Parts: PARTS="tracker pipeline ...",
# SKIP=soak; `$(BIN)/python benchmarks/run_results.py --list` names them with their commands.
results-speed: setup-dev
	$(BIN)/python benchmarks/run_results.py $(PARTS) $(if $(SKIP),--skip $(SKIP))

clean:
	rm -rf $(VENV) $(TRAIN_VENV) .pytest_cache

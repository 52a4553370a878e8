# The commands the README shows. `make demo` and `make test` create .venv on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: demo numerical test lint typecheck unit bench bench-threat profile nightly load topology nets clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

## demo: create .venv, install fleetsafe and run its main job (a small real campaign)
demo: $(STAMP)
	$(VENV)/bin/fleetsafe campaign run sumo_nets/campaigns/demo.toml --out out/demo

## numerical: the report's two-vehicle numerical study (no SUMO)
numerical: $(STAMP)
	$(VENV)/bin/fleetsafe paper numerical --out out/numerical

## test: lint, type-check and run the whole test suite
test: $(STAMP) lint typecheck unit

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: $(STAMP)
	$(VENV)/bin/mypy

# The suite in TEST_WORKERS processes (pytest-xdist), then the tests marked `serial` (they
# assert wall-time bounds) alone.
TEST_WORKERS ?= 2
unit: $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS) -m "not serial"
	$(PY) -m pytest -m serial

## bench-threat: rows per second of `fleetsafe threat` on 10^6 random pairs
bench-threat: $(STAMP)
	$(PY) -m bench.threat --rows 1000000

## bench: the benchmark harness (bench/): fleetsafe against plain sumo and SUMO's SSM device
bench: $(STAMP)
	$(PY) -m bench

## profile: pyinstrument profile of one reference run (p=1, guided, default telemetry), out/profile.html
profile: $(STAMP)
	$(PY) -m bench.profile

## nightly: the full regression suite against the committed baseline, report in out/nightly
nightly: $(STAMP)
	$(VENV)/bin/fleetsafe regress regression/nightly.toml \
		--baseline regression/baselines/nightly.json --report out/nightly

## load: 50 concurrent API clients submitting and polling for 60 s against a real server
load: $(STAMP)
	$(PY) -m api.loadtest --clients 50 --seconds 60

## topology: the docker/compose.yaml topology as local processes (service, router, Dask)
topology: $(STAMP)
	$(PY) -m service.topology up

## nets: rebuild the SUMO networks from their plain-XML sources
nets: $(STAMP)
	$(PY) -m sumo_nets.build

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache .hypothesis

# Every target does its own set-up: a fresh clone needs nothing but Python 3.11+.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install toxiproxy demo test test-quick stress bench soak lint format config-docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# TinyMPC 0.0.8 (the bench's peer; tests/bench checks it solves our QPs) pins scipy<1.12
# though it never imports scipy: installed without its dependencies so that it does not
# downgrade the project's numpy/scipy. It builds from source (a C++ compiler and CMake).
# The simulator's compiled step (sim/integrator.py) is built for both configurations with
# the machine's C compiler (into ~/.cache/antisway, or $ANTISWAY_CACHE); without one the
# simulator runs the same step in CasADi, and anything else is built at first use. The
# length fit's and the delay's kernels (controller/length_fit.c, controller/delay.c)
# likewise; without a compiler they run in numpy.
# pip -qq: errors only. setuptools' editable build prints an "InformationOnly" notice
# (folders named like the packages take precedence on import) on every install.
$(STAMP): pyproject.toml Makefile | $(BIN)/python
	$(BIN)/pip install --quiet --quiet -e '.[test]'
	$(BIN)/pip install --quiet --no-deps tinympc==0.0.8
	$(BIN)/python -c 'from sim.integrator import main; main()'
	$(BIN)/python -c 'from controller.length_fit_kernel import main; main()'
	$(BIN)/python -c 'from controller.delay_kernel import main; main()'
	touch $(STAMP)

install: $(STAMP)

# Toxiproxy (Shopify's fault-injecting TCP proxy), built from its Go module with the
# machine's Go (about 2 minutes): the binary `server` that tests/helpers/toxiproxy.py runs
# between the controller and the router (tests/antisway/test_faults_proxy.py, docs/faults.md).
TOXIPROXY := $(VENV)/toxiproxy/server
$(TOXIPROXY): | $(BIN)/python
	GOBIN=$(abspath $(VENV))/toxiproxy go install github.com/Shopify/toxiproxy/v2/cmd/server@v2.11.0

toxiproxy: $(TOXIPROXY)

demo: install
	$(BIN)/antisway run --config config/default.yaml --scenario config/scenarios/single_move.yaml --lockstep

# The suite in two parts: everything else on two workers, then the tests marked `alone`
# (they judge pacing or control quality on the wall clock) one after another with the
# machine to themselves. Under xdist an `alone` test waits for the other worker's test
# to end (tests/conftest.py's lock), which idled a worker for up to a minute. Both parts
# run whatever the first gave; the suite fails if either did.
PYTEST := $(BIN)/pytest -q -p no:cacheprovider
SHARED := -n 2 --dist worksteal

SUITE := $(PYTEST) $(SHARED) -m 'not alone'; shared=$$?; $(PYTEST) -p no:xdist -m alone; \
	alone=$$?; [ $$shared -eq 0 ] && [ $$alone -eq 0 ]

test: install toxiproxy
	$(SUITE)

test-quick: install
	$(PYTEST) $(SHARED) -m 'not slow'

# The suite STRESS_RUNS times back to back with two busy processes beside it (issue 22's
# stress run, about an hour for five); a line per run in runs/stress/summary.txt, each
# run's output beside it. Fails if any run failed.
STRESS_RUNS ?= 5
stress: install toxiproxy
	mkdir -p runs/stress
	$(BIN)/python -c 'while True: pass' & b1=$$!; $(BIN)/python -c 'while True: pass' & b2=$$!; \
	trap 'kill $$b1 $$b2' EXIT; failed=0; \
	for i in $$(seq $(STRESS_RUNS)); do \
	  ( $(SUITE) ) > runs/stress/run$$i.log 2>&1; rc=$$?; \
	  echo "$$(date -u +%FT%TZ) $$(git rev-parse --short HEAD) run $$i rc $$rc: $$(tail -n 1 runs/stress/run$$i.log)" \
	    | tee -a runs/stress/summary.txt; \
	  [ $$rc -eq 0 ] || failed=$$((failed + 1)); \
	done; \
	[ $$failed -eq 0 ]

bench: install
	$(BIN)/pip install --quiet --quiet -e '.[test,bench]'
	$(BIN)/python -m bench.run

# 10 minutes realtime, pushed and retargeted; RSS growth, deadline misses, latency.
# A shorter try: make soak SOAK_ARGS="--duration-s 60 --warmup-s 20"
SOAK_ARGS ?=
soak: install
	$(BIN)/python -m bench.soak $(SOAK_ARGS)

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: install
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

clean:
	rm -rf $(VENV) build *.egg-info runs .pytest_cache

# Regenerates docs/configuration.md's config-key table from the settings types.
config-docs: install
	$(BIN)/python -c "import re, pathlib; from antisway.config import config_keys_markdown as t; \
	p = pathlib.Path('docs/configuration.md'); \
	p.write_text(re.sub(r'(?s)(<!-- config-keys:start -->\n).*?(<!-- config-keys:end -->)', lambda g: g[1] + t() + g[2], p.read_text()))"

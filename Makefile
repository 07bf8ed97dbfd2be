# Two commands on a fresh machine: `make demo` and `make test`. Both create .venv and install the
# project (editable) under constraints.txt first: `make demo` what the demo runs, `make test` every
# extra and the dev tools.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.sncm-installed
OUT ?= runs/demo

.PHONY: install test test-fast test-long lint system-deps demo demo-quick bench clean proto

DEMO_STAMP := $(VENV)/.sncm-demo-installed
# TORCH_INDEX: where torch comes from when pip's own configuration would resolve the CUDA build (an
# ordinary Linux machine: `make demo TORCH_INDEX=https://download.pytorch.org/whl/cpu`); empty: pip's
# default indexes (these machines' pip configuration serves the CPU build).
TORCH_INDEX ?=
PIP := $(PY) -m pip install -q --disable-pip-version-check -c constraints.txt
TORCH_FIRST = $(if $(TORCH_INDEX),$(PIP) --index-url $(TORCH_INDEX) torch,true)

# the whole project with the test and lint tools (`make test`)
$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(TORCH_FIRST)
	$(PIP) -e '.[all]'
	touch $(STAMP) $(DEMO_STAMP)

# what the demo runs, no more: training, export, serving, the simulator and the evaluation
$(DEMO_STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(TORCH_FIRST)
	$(PIP) -e '.[workflows,openvino]'
	touch $(DEMO_STAMP)

install: $(STAMP)

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

# promtool/prometheus (Debian's `prometheus`) check the alert rules and run every dashboard query in
# tests/docker; chromium (Debian's) loads the dashboard of a live server in tests/service. Installed
# here when missing so a fresh machine runs those tests instead of skipping them.
system-deps:
	@command -v promtool >/dev/null 2>&1 || { command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ] && \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends prometheus >/dev/null; } \
	  || echo "warning: promtool not installed; tests/docker skips its promtool checks"
	@command -v chromium >/dev/null 2>&1 || { command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ] && \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null; } \
	  || echo "warning: chromium not installed; tests/service skips the dashboard-in-a-browser test"

# Two xdist workers, one module per worker at a time (--dist loadfile: a module's fixtures are built
# once): the 2-core machines run the suite in about 60 % of the serial time. TEST_JOBS=0 runs it serially.
# --no-loadscope-reorder keeps tests/conftest.py's order (the minute-long single-test modules first):
# xdist >= 3.6 otherwise sorts modules by their number of tests, which sent those modules last, onto
# whichever worker was free, after everything else.
# --durations=15: the slowest tests are named at the end of every run (CI's included), where the
# suite's ~10-minute budget is watched.
TEST_JOBS ?= 2
PYTEST_ARGS ?=
test: install lint system-deps
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist loadfile --no-loadscope-reorder --durations=15 -m "not long" $(PYTEST_ARGS)

# The suite without the tests marked slow (end-to-end runs): for a developer's edit-test loop.
test-fast: install lint
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist loadfile --no-loadscope-reorder -m "not slow and not long"

# The experiments' whole QUICK variants (the converged study's: the NoCrash recipe's stages per cell,
# the curve, the end point, the report), 10-25 minutes each on 2 cores: before a change to a recipe.
test-long: install
	$(PY) -m pytest -q -m long --durations=15

demo: $(DEMO_STAMP)
	$(VENV)/bin/sncm demo --out $(OUT)

demo-quick: $(DEMO_STAMP)
	$(VENV)/bin/sncm demo --quick --out runs/demo-quick

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache *.egg-info

# The gRPC wire contract: sncm/grpc_v2/protocol.desc from the .proto files beside it (committed;
# tests/service/test_grpc.py checks it matches them). grpcio-tools comes with the dev extra.
proto: install
	cd sncm/grpc_v2 && ../../$(PY) -m grpc_tools.protoc -I. --descriptor_set_out=protocol.desc inference.proto health.proto

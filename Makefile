# The README's two commands: `make demo` and `make test`. Both create or update .venv
# from pyproject.toml and depend on nothing installed by hand.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SCENARIO ?= scenarios/paper-torus.toml
OUT    ?= runs/demo

.PHONY: demo test test-fast test-slow bench venv clean sysdeps

venv: $(STAMP)

$(STAMP): pyproject.toml setup.py cgvf/_core.c swarm/_wire.c
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,view]'
	# MAVProxy is the ground station nobody here wrote, used by the interop tests.
	# --no-deps: its GUI dependencies (wxPython, opencv) are not needed headless.
	$(PY) -m pip install --quiet --no-deps mavproxy
	@touch $(STAMP)

# What the tests need from Debian: iproute2 and nftables for cgvf up --hosts and
# tests/system/test_netns.py (root; as another user those tests skip), Chromium for the live
# view's browser test. CI runs as root: install them when missing.
APT_TEST := iproute2 nftables chromium
sysdeps:
	@if [ "$$(id -u)" = 0 ] && ! { command -v ip && command -v nft && command -v chromium; } >/dev/null; then \
		apt-get install -y --no-install-recommends $(APT_TEST) >/dev/null \
		|| { apt-get update -qq && apt-get install -y --no-install-recommends $(APT_TEST) >/dev/null; }; \
	fi

demo: $(STAMP)
	$(VENV)/bin/cgvf up $(SCENARIO) --out $(OUT) --overwrite

# Each ring in two invocations: the untimed tests (marker "untimed": every unit test, and the
# offline simulations and argument checks of tests/system) on both cores, one file per worker so
# that a module's fixtures are built once; then the tests that time real processes, one at a
# time. BDF's LU runs on OpenBLAS, whose second thread spins against the other worker's: one
# thread each (the estimator case: 29 s alone, 74 s beside another test with two threads).
UNTIMED := OPENBLAS_NUM_THREADS=1 $(PY) -m pytest -q -n 2 --dist loadfile --durations=15
TIMED   := $(PY) -m pytest -q --durations=30
FAST_UNTIMED := $(UNTIMED) -m "untimed and not slow"
FAST_TIMED   := $(TIMED) -m "not untimed and not slow"
SLOW_UNTIMED := $(UNTIMED) -m "untimed and slow"
SLOW_TIMED   := $(TIMED) -m "slow and not untimed"

test: $(STAMP) sysdeps
	$(FAST_UNTIMED)
	$(FAST_TIMED)
	$(SLOW_UNTIMED)
	$(SLOW_TIMED)

test-fast: $(STAMP) sysdeps
	$(FAST_UNTIMED)
	$(FAST_TIMED)

test-slow: $(STAMP) sysdeps
	$(SLOW_UNTIMED)
	$(SLOW_TIMED)

bench: $(STAMP)
	$(PY) -m bench

clean:
	rm -rf $(VENV) runs .pytest_cache

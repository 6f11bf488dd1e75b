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

$(STAMP): pyproject.toml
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

# The fast ring in two invocations: the unit tests (pure, untimed) on both cores, one file per
# worker so a module's fixtures are built once; then the integration and system tests one at a
# time, since they time real processes. The slow ring after both.
FAST_UNIT   := $(PY) -m pytest tests/unit -m "not slow" -q -n 2 --dist loadfile --durations=15
FAST_SYSTEM := $(PY) -m pytest tests/integration tests/system tests/sitl -m "not slow" -q --durations=30

test: $(STAMP) sysdeps
	$(FAST_UNIT)
	$(FAST_SYSTEM)
	$(PY) -m pytest -m slow -q --durations=30

test-fast: $(STAMP) sysdeps
	$(FAST_UNIT)
	$(FAST_SYSTEM)

test-slow: $(STAMP) sysdeps
	$(PY) -m pytest -m slow -q --durations=30

bench: $(STAMP)
	$(PY) -m bench

clean:
	rm -rf $(VENV) runs .pytest_cache

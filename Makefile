# The README's two commands: `make demo` and `make test`. Both create or update .venv
# from pyproject.toml and depend on nothing installed by hand.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
SCENARIO ?= scenarios/paper-torus.toml
OUT    ?= runs/demo

.PHONY: demo test test-fast test-slow bench venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,view]'
	# Chromium for the live view's browser test; Debian's package, installed when we may.
	@command -v chromium >/dev/null || command -v chromium-browser >/dev/null || \
	  { if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then apt-get install -y -q chromium; \
	    else echo "note: apt-get install chromium for tests/system/test_view_browser.py (fails in CI)"; fi; }
	# MAVProxy is the ground station nobody here wrote, used by the interop tests.
	# --no-deps: its GUI dependencies (wxPython, opencv) are not needed headless.
	$(PY) -m pip install --quiet --no-deps mavproxy
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/cgvf up $(SCENARIO) --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q
	$(PY) -m pytest -m slow -q

test-fast: $(STAMP)
	$(PY) -m pytest -m "not slow" -q

test-slow: $(STAMP)
	$(PY) -m pytest -m slow -q

bench: $(STAMP)
	$(PY) -m bench

clean:
	rm -rf $(VENV) runs .pytest_cache

# One-command set-up: every target creates .venv from the pinned lock when it is missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-durations test-fast lint format docs bench browser gl clean-venv

$(STAMP): requirements-lock.txt pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (Python 3.11 is required)"; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -r requirements-lock.txt
	$(BIN)/pip install --quiet --no-deps -e .
	$(BIN)/python -c "from ask4help.rl.gru_kernel import main; main()"
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/ask4help demo

# The real-browser test of `ask4help human serve` drives Debian's chromium (Playwright cannot download its
# own browser here): installed when missing and apt-get is usable; otherwise that test says why it skips.
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian's chromium for the browser test"; \
	    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } \
	      || echo "warning: apt-get could not install chromium: the browser test will be skipped"; \
	  else echo "warning: chromium is missing and apt-get is not usable here: the browser test will be skipped"; fi; }

# MiniWorld (the objectnav3d task) renders headless through EGL with Mesa's software rasteriser; the
# wheels do not bring it, Debian does. Installed when missing; without them its tests fail (never skip).
GL_PACKAGES := libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libglu1-mesa
gl:
	@missing="$$(for p in $(GL_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done | tr '\n' ' ')"; \
	if [ -n "$${missing% }" ]; then \
	  if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    echo "installing Mesa's EGL for MiniWorld: $$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else echo "error: MiniWorld's headless rendering needs the Debian packages: $$missing"; exit 2; fi; fi

# Two pytest workers (pytest-xdist), one per core; a test file stays on one worker (its module fixtures
# are built once), and the files go out longest first (tests/conftest.py sorts them by
# tests/durations.json). TEST_WORKERS=0 runs the suite in this process.
TEST_WORKERS ?= 2
PYTEST := $(BIN)/python -m pytest -q -ra -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder
test: $(STAMP) browser gl lint
	$(PYTEST)

# Measures each test file's seconds again into tests/durations.json (a whole `make test` run): commit it
# when files were added or got slower, so the longest files keep starting first.
test-durations: $(STAMP) browser gl
	$(PYTEST) --write-durations tests/durations.json

# ruff (configured in pyproject.toml): the lint rules and the formatting, checked; `make format` applies both.
LINTED := src tests benchmarks examples docs/_hooks
lint: $(STAMP)
	$(BIN)/ruff check $(LINTED)
	$(BIN)/ruff format --check $(LINTED)

format: $(STAMP)
	$(BIN)/ruff check --fix $(LINTED)
	$(BIN)/ruff format $(LINTED)

# The docs site (MkDocs + Material, docs/ and mkdocs.yml) into site/; strict: a broken link, a page missing
# from the nav or a bad API reference fails it. tests/test_docs.py runs the same strict build in `make test`.
docs: $(STAMP)
	$(BIN)/mkdocs build --strict

# The edit loop: the suite without the tests marked slow (those that train, serve or render). CI runs
# `make test`, which runs everything. Mesa's EGL (gl) still: the 3D task's test files import pyglet's GL.
test-fast: $(STAMP) gl
	$(PYTEST) -m "not slow"

bench: $(STAMP) gl
	$(BIN)/pip install --quiet stable-baselines3==2.9.2
	cd benchmarks && ../$(BIN)/python run_all.py

clean-venv:
	rm -rf $(VENV)

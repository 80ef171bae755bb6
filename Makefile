# Two commands do all set-up on a fresh clone: `make demo` and `make test`.
#   make test       lint, then the whole suite (what CI runs)
#   make test-fast  the pure suite: no bus, no Zenoh, nothing slow (a quick loop)
#   make lint       ruff, the import-layer contracts, mypy (strict on protocol/ and tuner/design/)
#   make bench      every benchmark in bench/ (by hand; prints ratios to baselines)
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
FAST   := not slow and not bus and not zenoh and not browser

.PHONY: demo test test-fast lint bench clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(VENV)/.installed: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e .
	touch $@

$(VENV)/.installed-test: pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e '.[test,lint]'
	touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/tuner demo --report out/demo

lint: $(VENV)/.installed-test
	$(VENV)/bin/ruff check .
	$(VENV)/bin/lint-imports
	$(VENV)/bin/mypy --strict protocol
	$(VENV)/bin/mypy --strict tuner/design
	$(VENV)/bin/mypy drive_emulator tuner

test: lint
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	  echo "no chromium: the browser tests are skipped (install it: sudo apt-get install -y chromium)"
	$(PY) -m pytest

test-fast: $(VENV)/.installed-test
	$(PY) -m pytest -m "$(FAST)"

bench: $(VENV)/.installed-test
	@set -e; for b in bench/*.py; do echo "== $$b"; $(PY) $$b; done

clean:
	rm -rf $(VENV) out build *.egg-info

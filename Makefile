# Every target sets itself up: it creates .venv when missing and (re)installs the project
# when pyproject.toml changed since the last install; otherwise it starts at once.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.btmg-oc-installed

.PHONY: demo test test-slow bench clean-venv

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first, pinned: the CPU build on disk (a bare `torch` would pull a CUDA build).
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/btmg-oc demo

test: $(STAMP)
	bash tests/setup_browser.sh
	bash tests/setup_postgres.sh
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/ruff check .
	$(PY) -m pytest

test-slow: $(STAMP)
	$(PY) -m pytest -m slow

bench: $(STAMP)
	$(PY) -m benchmarks

clean-venv:
	rm -rf $(VENV)

# Two entry points, both self-contained on a fresh machine with Python 3.11:
#   make run   - the dashboard on its embedded defaults
#   make test  - lint and the whole test suite
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

.PHONY: run test bench plots

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

run: $(VENV)/.installed
	$(VENV)/bin/hydroarm plot --out out
	$(VENV)/bin/hydroarm ik --robot hrm7 --joints 0 -0.5 0.5 1 0 0 0

test: $(VENV)/.installed
	$(PY) -m ruff check .
	$(PY) -m pytest

bench: $(VENV)/.installed
	$(PY) -m pip install -q -e '.[bench]'
	$(PY) benchmarks/ik.py

plots: $(VENV)/.installed
	$(VENV)/bin/hydroarm plot --out docs/img

# Two entry points, both self-contained on a fresh machine with Python 3.11:
#   make run   - the dashboard on its embedded defaults
#   make test  - lint and the whole test suite
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

.PHONY: run test bench plots screenshots system-deps

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $@

run: $(VENV)/.installed
	$(VENV)/bin/hydroarm serve

# What the tests need from Debian: chromium for the browser tests (playwright's own browser
# download is not used), openssl for the TLS deployment tests' certificates, docker-compose to
# validate docker/compose.yaml (no Docker engine is needed for `config`).
SYSTEM_TOOLS := chromium openssl docker-compose
system-deps:
	@missing=""; for t in $(SYSTEM_TOOLS); do command -v $$t >/dev/null 2>&1 || missing="$$missing $$t"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian's$$missing for the tests"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; fi

test: $(VENV)/.installed system-deps
	$(PY) -m ruff check .
	$(PY) -m pytest

bench: $(VENV)/.installed
	$(PY) -m pip install -q -e '.[bench]'
	$(PY) benchmarks/ik.py

plots: $(VENV)/.installed
	$(VENV)/bin/hydroarm plot --out docs/img

screenshots: $(VENV)/.installed system-deps
	$(PY) scripts/screenshots.py --out docs/img
	$(PY) scripts/envelope_screenshot.py --out docs/img

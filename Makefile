# Two set-up commands (see README): `make run` and `make test`. Each creates .venv when needed.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test test-vcan bench venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/mrd-rig --scenario bump --controllers adaptive,gradient,passive,skyhook

test: $(STAMP)
	$(PY) -m pytest -q

# Real SocketCAN: on the host when it has vcan, else inside one virtme-ng VM (see docs/vcan.md)
test-vcan: $(STAMP)
	tests/vm/run_vcan_suite.sh

bench: $(STAMP)
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info

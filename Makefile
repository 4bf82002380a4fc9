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
# (exit 77 from the script: a prerequisite is missing; reported as a skip)
test-vcan: $(STAMP)
	@rc=0; tests/vm/run_vcan_suite.sh || rc=$$?; \
	if [ $$rc = 77 ]; then echo "vcan suite SKIPPED: a prerequisite is missing (see above)"; rc=0; fi; exit $$rc

bench: $(STAMP)
	$(PY) bench/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info

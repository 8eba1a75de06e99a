# The two commands of the quick start. Each sets up .venv (once, and again when
# pyproject.toml changes) and then does its job.
#
#   make paper      # hilbench paper: Table I through the bench, into ./hilbench-out
#   make test       # the test suite on this host (no VM, nothing downloaded), on every core
#   make test-fast  # the same without the slow tests (-m "not slow"): the edit-test loop
#   make test-vcan  # the vcan tests inside a QEMU VM (fetches a Debian kernel once)
#
# PYTHON picks the interpreter for the venv (3.11 or newer); ARGS passes options on,
# e.g. make paper ARGS="--ecu-period 0.01", make test ARGS="-k metrics".

PYTHON ?= python3
VENV   := .venv
STAMP  := $(VENV)/.installed

.PHONY: paper test test-fast test-vcan lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

paper: $(STAMP)
	$(VENV)/bin/hilbench paper $(ARGS)

test: $(STAMP)
	$(VENV)/bin/python -m pytest -m "not vm" -n auto $(ARGS)

test-fast: $(STAMP)
	$(VENV)/bin/python -m pytest -m "not vm and not slow" $(ARGS)

test-vcan: $(STAMP)
	$(VENV)/bin/python -m pytest -m vm -rA $(ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

bench: $(STAMP)
	$(VENV)/bin/python tools/benchmark.py $(ARGS)

clean:
	rm -rf $(VENV) hilbench-out .pytest_cache *.egg-info

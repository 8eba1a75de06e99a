# The two commands of the quick start. Each sets up .venv (once, and again when
# pyproject.toml changes) and then does its job.
#
#   make paper      # hilbench paper: Table I through the bench, into ./hilbench-out
#   make test       # the test suite on this host (no VM, nothing downloaded), on every core
#   make test-fast  # the same without the slow tests (-m "not slow"): the edit-test loop
#   make test-vcan  # the vcan tests inside a QEMU VM (fetches a Debian kernel once)
#   make docs       # the Sphinx site into docs/_build/html (installs the docs extra once)
#   make docs-figures  # rerun the tools/ scripts behind the docs' tables and figures
#
# PYTHON picks the interpreter for the venv (3.11 or newer); ARGS passes options on,
# e.g. make paper ARGS="--ecu-period 0.01", make test ARGS="-k metrics".

PYTHON ?= python3
VENV   := .venv
STAMP  := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.docs-installed

.PHONY: paper test test-fast test-vcan lint bench docs docs-figures clean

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

$(DOCS_STAMP): $(STAMP)
	$(VENV)/bin/python -m pip install --quiet -e ".[test,docs]"
	touch $(DOCS_STAMP)

# -E: read every page afresh, so the generated reference follows the code; -W: a warning
# (a broken link, a missing page, a docstring that does not parse) fails the build.
docs: $(DOCS_STAMP)
	$(VENV)/bin/sphinx-build -E -W --keep-going -q -b html docs docs/_build/html

docs-figures: $(STAMP)
	$(VENV)/bin/python tools/docs_figures.py $(ARGS)

bench: $(STAMP)
	$(VENV)/bin/python tools/benchmark.py $(ARGS)

clean:
	rm -rf $(VENV) hilbench-out .pytest_cache *.egg-info docs/_build

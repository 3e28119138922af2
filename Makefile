# Quick start: `make demo` then `make test`. Both make the virtual environment they need.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
STAMP   = $(VENV)/.installed
# the tested releases; CONSTRAINTS= (empty) takes the newest that pyproject.toml allows
CONSTRAINTS ?= constraints.txt

.PHONY: demo test venv bench clean

$(STAMP): pyproject.toml $(CONSTRAINTS)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet $(if $(CONSTRAINTS),-c $(CONSTRAINTS)) -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/stiacciato build jobs/piazza

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/heightmap.py

clean:
	rm -rf $(VENV) jobs/*/out

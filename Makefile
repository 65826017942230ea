# Quick start: `make demo` runs the whole job on the shipped defaults, `make test` runs the tests.
# Both create .venv on first use and install what they need from PyPI.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,bench,peers]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/resonance demo

test: $(STAMP)
	$(BIN)/ruff check dynamics intent sim tests
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/resonance bench gmr
	$(BIN)/resonance bench lasa

clean:
	rm -rf out .pytest_cache .ruff_cache .hypothesis

# Quick start: `make demo` runs the whole job on the shipped defaults, `make test` runs the tests.
# Both create .venv on first use and install what they need from PyPI.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test robustness lint bench clean

# The packages at the versions the published figures were measured with (constraints.txt).
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test,bench,peers]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/resonance demo

# The suite on every core, at most four worker processes (pytest-xdist; each worker trains
# the session's shared models once, so more workers than that mostly repeat them).
test: lint
	$(BIN)/python -m pytest -q -n auto --maxprocesses 4

lint: $(STAMP)
	$(BIN)/ruff check dynamics intent sim tests

# The robustness properties and the command-line fuzz with ten times the examples (new ones
# every run), on every core as `test` runs, then the envelope's figures: completion under
# noise, gaps and other rates, and through the simulated iCub (about 8 minutes here).
robustness: $(STAMP)
	HYPOTHESIS_PROFILE=robustness $(BIN)/python -m pytest -q -n auto --maxprocesses 4 \
		tests/test_robustness.py tests/test_cli_fuzz.py --hypothesis-show-statistics
	PYTHONPATH=. $(BIN)/python tests/robustness_envelope.py --sim

bench: $(STAMP)
	$(BIN)/resonance bench gmr
	$(BIN)/resonance bench lasa

clean:
	rm -rf out .pytest_cache .ruff_cache .hypothesis

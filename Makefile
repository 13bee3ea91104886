# The two set-up commands of the README. Both create .venv and install everything first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install bench mutation fuzz

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[all]'
	# trackeval declares the GUI opencv-python, which would replace the headless wheel: no deps.
	$(BIN)/pip install --quiet --no-deps 'trackeval==1.3.0'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/fleetmine demo

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 --timeout 900

bench: $(STAMP)
	for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

# Mutation testing of the modules the figures rest on (tools/mutation.py; slow: not in `make test`).
mutation: $(STAMP)
	$(BIN)/pip install --quiet 'mutmut==3.8.1'
	$(BIN)/python tools/listed_mutations.py
	$(BIN)/python tools/mutation.py

# The full fuzz campaign: 10,000 damaged inputs per reader (tests/fuzz; about an hour on two cores).
fuzz: $(STAMP)
	$(BIN)/python -m pytest -q -m fuzz -s tests/fuzz

# boomstate: `make demo` runs the appliance's main job on the simulated crane, `make test` tests.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: venv test lint demo bench recording clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

test: lint
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/boomstate demo

bench: $(STAMP)
	$(BIN)/boomstate bench

# regenerate the reference recording (a test checks that it is reproducible)
recording: $(STAMP)
	$(BIN)/boomstate sim --duration 40 --seed 1 --out recordings/cycle-40s.mcap

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache

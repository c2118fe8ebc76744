# Two commands matter: `make run` and `make test`. Both bootstrap .venv from pyproject.toml.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SYSTEM := $(VENV)/.system

.PHONY: run test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,dev]'
	touch $(STAMP)

# Debian packages that some tests drive for real (chromium, mosquitto): installed when we are root
# and apt can reach them; otherwise those tests skip and say why. Never fails the build.
$(SYSTEM): tools/system-packages | $(STAMP)
	tools/system-packages
	touch $(SYSTEM)

run: $(STAMP)
	$(BIN)/idrive demo

# two workers: CI and the tablet-class bench machines have two cores; a file with costly module
# fixtures keeps its tests on one worker (pytest.mark.xdist_group, --dist loadgroup)
JOBS ?= 2
test: $(STAMP) $(SYSTEM)
	$(BIN)/python -m pytest -n $(JOBS) --dist loadgroup

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BIN)/idrive bench

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .hypothesis

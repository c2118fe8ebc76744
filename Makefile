# Two commands matter: `make run` and `make test`. Both bootstrap .venv from pyproject.toml.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
SYSTEM := $(VENV)/.system

.PHONY: run test lint bench clean

# Each step says what it does: a fresh install takes a minute or two, and pip shows what it fetches.
# setuptools' "Editable installation" note (information, not a deprecation: this is a flat layout on
# purpose) is filtered; any real warning still shows.
export PIP_DISABLE_PIP_VERSION_CHECK := 1
$(STAMP): pyproject.toml
	@echo "==> creating the virtual environment $(VENV) ($(PYTHON))"
	$(PYTHON) -m venv $(VENV)
	@echo "==> upgrading pip in $(VENV)"
	$(BIN)/python -m pip install --quiet --upgrade pip
	@echo "==> installing idrive and its dependencies into $(VENV) (a minute or two on a fresh clone)"
	PYTHONWARNINGS="ignore:Editable installation:UserWarning" \
	    $(BIN)/python -m pip install --progress-bar off -e '.[test,dev]'
	@echo "==> $(VENV) is ready"
	touch $(STAMP)

# Debian packages that some tests drive for real (chromium, mosquitto): installed when we are root
# and apt can reach them; otherwise those tests skip and say why. Never fails the build.
$(SYSTEM): tools/system-packages | $(STAMP)
	tools/system-packages
	touch $(SYSTEM)

run: $(STAMP)
	@echo "==> the simulated robot drives configs/missions/demo.toml (idrive demo; Ctrl-C stops it)"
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

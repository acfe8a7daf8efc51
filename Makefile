# `make demo` and `make test` work from a fresh clone with only Python 3.11 and pip.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
export SDL_VIDEODRIVER := dummy

.PHONY: setup demo test clean

$(BIN)/activate:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# torch first, pinned: a bare torch requirement would pull a multi-GB GPU build.
$(VENV)/.installed: $(BIN)/activate pyproject.toml
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test]'
	touch $@

setup: $(VENV)/.installed

demo: setup
	$(BIN)/tnt-plan generate --scenario highway --episodes 2 --seed 0 --workers 2 --out data/demo-highway
	$(BIN)/tnt-plan inspect data/demo-highway

test: setup
	$(BIN)/python -m pytest -n 2 -q

clean:
	rm -rf $(VENV) data/demo-highway

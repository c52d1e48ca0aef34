# Two commands: `make demo` runs the main job on the digital twin, `make test` runs the checks.
# Both create .venv with the project and its extras on first use.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast lint types pytest bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/inhand-hub demo $(DEMO_ARGS)

SOURCES := inhand common edge hub twin experiments
# mypy finds modules by folder, so it reads the inhand package through a tree of links that
# mirrors pyproject.toml's package-dir mapping (the installed package needs none).
TYPECHECK := $(VENV)/typecheck

lint: $(STAMP)
	$(BIN)/ruff check $(SOURCES) tests bench

types: $(STAMP)
	rm -rf $(TYPECHECK) && mkdir -p $(TYPECHECK)/inhand
	ln -s $(CURDIR)/inhand/__init__.py $(TYPECHECK)/inhand/__init__.py
	for d in common edge hub twin experiments; do ln -s $(CURDIR)/$$d $(TYPECHECK)/inhand/$$d; done
	MYPYPATH=$(TYPECHECK) $(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

test: lint types pytest

# The unit tests only: no processes, Zenoh sessions or ptys (tests marked system or slow).
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not system and not slow" $(PYTEST_ARGS)

bench: $(STAMP)
	for b in bench/[a-z]*.py; do n=$$(basename $$b .py); echo "== bench.$$n"; \
	  $(BIN)/python -m bench.$$n || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache

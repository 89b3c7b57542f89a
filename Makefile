# qmhil — every target bootstraps .venv from the project's own files.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv run sitl test lint bench clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev,bench]'
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/qmhil run configs/transport.toml --out runs/transport

sitl: run

lint: $(STAMP)
	$(BIN)/ruff check qmhil firmware_mocks tests
	$(BIN)/mypy

test: $(STAMP) lint
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/qmhil bench allocation
	$(BIN)/qmhil bench run

clean:
	rm -rf runs .pytest_cache .mypy_cache .ruff_cache

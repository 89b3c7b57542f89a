# qmhil — every target bootstraps .venv from the project's own files.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv run sitl test lint bench figures clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev,bench]'
	touch $(STAMP)

venv: $(STAMP)

# --force on transport and paper_fig5: the provisional grasp-stability bound refuses them (`qmhil check`)
run: $(STAMP)
	$(BIN)/qmhil run configs/transport.toml --out runs/transport --force

sitl: $(STAMP)
	$(BIN)/qmhil sitl configs/transport.toml --node-lag 1 --out runs/transport-sitl --force

lint: $(STAMP)
	$(BIN)/ruff check qmhil firmware_mocks tests
	$(BIN)/mypy

test: $(STAMP) lint
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/qmhil bench allocation
	$(BIN)/qmhil bench run
	$(BIN)/qmhil bench log

# Fig. 4/5 runs and their `qmhil log plot` PNGs (docs/figures/paper_fig{4,5}/*.png)
figures: $(STAMP)
	$(BIN)/qmhil run configs/paper_fig4.toml --out runs/paper_fig4 --quiet
	$(BIN)/qmhil log plot runs/paper_fig4/run.mcap --out docs/figures/paper_fig4
	$(BIN)/qmhil run configs/paper_fig5.toml --out runs/paper_fig5 --quiet --force
	$(BIN)/qmhil log plot runs/paper_fig5/run.mcap --out docs/figures/paper_fig5

clean:
	rm -rf runs .pytest_cache .mypy_cache .ruff_cache

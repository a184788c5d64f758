# lipanim — `make help` lists the targets. Everything runs inside .venv, made on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
NODE_STAMP := node_modules/.installed-stamp

.PHONY: help install demo test lint bench stress perturb regress clean

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-8s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

$(NODE_STAMP): package.json package-lock.json
	npm ci --no-audit --no-fund --loglevel=error
	touch $(NODE_STAMP)

install: $(STAMP) $(NODE_STAMP) ## create .venv, install lipanim, its test tools and the glTF validator

demo: $(STAMP) ## the main job on the bundled clean session: track, animate, USD + GLB, preview -> demo_out/
	$(BIN)/lipanim demo --out demo_out

test: $(STAMP) $(NODE_STAMP) lint ## lint, then run every test
	$(BIN)/pytest -q

lint: $(STAMP) ## ruff over the code and tests
	$(BIN)/ruff check lipanim tests bench

bench: $(STAMP) ## benchmarks: prints and writes bench/out/results.md
	$(BIN)/python bench/run.py

stress: $(STAMP) ## tracking on 24 harder synthetic sessions (made once, ~30 min): bench/out/stress.md
	$(BIN)/python bench/stress.py

perturb: $(STAMP) ## tracking on clean and hard with their frames changed (~1.5 min): bench/out/perturb.md
	$(BIN)/python bench/perturb.py

regress: $(STAMP) ## every sample session through the pipeline, errors vs thresholds
	$(BIN)/lipanim regress --out regress_out

clean: ## remove the venv and generated outputs
	rm -rf $(VENV) node_modules demo_out regress_out bench/out .pytest_cache .ruff_cache

# Self-documenting: every target with a "## " comment is listed by `make help`.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SAMPLE ?= sample
CORPUS ?= corpus
PYTEST_ARGS ?=
BENCH_ARGS ?=

.DEFAULT_GOAL := help
.PHONY: help install run test test-fast lint format bench docs classifier clean

help: ## list the targets
	@grep -hE '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*## "}; {printf "  make %-10s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml scripts/install.sh
	@PYTHON=$(PYTHON) VENV=$(VENV) bash scripts/install.sh
	@touch $(STAMP)

install: $(STAMP) ## create .venv and install everything (idempotent; says what it does)

run: $(STAMP) ## render the built-in synthetic suite, annotate it with every stage, evaluate against its GT
	@test -f $(SAMPLE)/videos.txt || $(BIN)/annotate synth $(SAMPLE) --suite
	$(BIN)/annotate run --stage all $(SAMPLE)/videos.txt --workdir $(SAMPLE)/work --config configs/sample.toml
	$(BIN)/annotate status $(SAMPLE)/work
	$(BIN)/annotate eval --workdir $(SAMPLE)/work --gt $(SAMPLE)/gt

test: $(STAMP) ## run the whole test suite (unit, real data, Ray)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

test-fast: $(STAMP) ## tests without the slow and Ray ones
	$(BIN)/python -m pytest -m "not slow and not ray" $(PYTEST_ARGS)

lint: $(STAMP) ## ruff lint and format check
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP) ## ruff format and autofix
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP) ## run the benchmarks, writing their tables into docs/benchmarks.md (BENCH_ARGS="--only SECTION")
	$(BIN)/python benchmarks/run_all.py $(BENCH_ARGS)

docs: $(STAMP) ## regenerate docs/configuration.md from the stage configs
	$(BIN)/annotate config show --markdown > docs/configuration.md

classifier: $(STAMP) ## build the quality corpus (resumable; hours on 2 cores), retrain and ship the default model
	OMP_NUM_THREADS=1 $(BIN)/annotate classifier corpus $(CORPUS) -j 1 --perturbed 3
	OMP_NUM_THREADS=1 $(BIN)/annotate classifier fit $(CORPUS)/corpus.parquet --augmented --min-recall 0.95 --doc docs/benchmarks.md

clean: ## remove the sample data and caches (keeps .venv)
	rm -rf $(SAMPLE) .pytest_cache .ruff_cache

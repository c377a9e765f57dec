# Two promises (README): `make demo` and `make test` work on a fresh machine.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
TSTAMP  := $(VENV)/.installed-test
BSTAMP  := $(VENV)/.installed-bench
# glibc would otherwise hand >32 MB tensors back to the OS on every free (notes/IK_SPEED.md)
export MALLOC_MMAP_MAX_ := 0
export MALLOC_TRIM_THRESHOLD_ := 100000000000

.PHONY: demo test lint bench bench-quick stress samples clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e .
	touch $@

$(TSTAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e '.[test]'
	touch $@ $(STAMP)

$(BSTAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install -q -e '.[test,bench]'
	touch $@ $(TSTAMP) $(STAMP)

# exit status 1 = a session failed: S06 of the sample archive fails on purpose (data_samples/README.md)
demo: $(STAMP)
	@$(BIN)/mocap run data_samples --out out; rc=$$?; if [ $$rc -gt 1 ]; then exit $$rc; fi; \
	echo "demo: open out/report.html -- S05's QC flag and S06's failure are planted (data_samples/README.md)"

# lint + format check + types (configured in pyproject.toml), then the whole suite
lint: $(TSTAMP)
	$(BIN)/ruff check pipeline tests benchmarks
	$(BIN)/ruff format --check pipeline tests benchmarks
	$(BIN)/mypy pipeline

test: lint
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=25 tests

bench: $(BSTAMP)
	$(BIN)/python -m benchmarks

# same JSON lines and final ratio line, fewer frames and repeats (<= 4 min)
bench-quick: $(BSTAMP)
	$(BIN)/python -m benchmarks --quick

# the long fault-injection campaign of issue 14 (kill/resume, fuzzing, planted, hostile names)
stress: $(TSTAMP)
	$(BIN)/python -m benchmarks.stress

samples: $(STAMP)
	$(BIN)/python -m pipeline.synth --archive data_samples --seed 20261213 --plan samples

clean:
	rm -rf $(VENV) out .pytest_cache .mypy_cache .ruff_cache

# panelrectify: `make demo` and `make test` are all a fresh machine needs.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
WARM := $(VENV)/.numba-warm
SOURCES := $(shell find src -name '*.py')

.PHONY: install demo test test-slow bench bench-ab bench-baseline clean

install: $(WARM)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --upgrade pip
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $(STAMP)

# compile every numba kernel into its on-disk cache (src/**/__pycache__), so that the first demo,
# CLI call and test run at warm speed; redone when a source file changes (numba's cache is keyed
# by the source file's timestamp)
$(WARM): $(STAMP) $(SOURCES)
	$(BIN)/python -m panelrectify._warm
	touch $(WARM)

demo: install
	$(BIN)/panelrectify demo

# two pytest-xdist workers on the 2-core machine: 286 s against 392 s in one process (loaded)
test: install
	$(BIN)/python -m pytest -m "not slow" -q -n 2

test-slow: install
	$(BIN)/python -m pytest -m slow -q

bench: install
	$(BIN)/python bench/run_bench.py
	$(BIN)/python bench/bench_rectify.py
	$(BIN)/python bench/bench_accuracy.py
	$(BIN)/python bench/bench_batch.py
	$(BIN)/python bench/bench_report.py

# this checkout against another one (REF=path of its repository root), interleaved in one process
bench-ab: install
	$(BIN)/python bench/ab_checkouts.py --a $(REF) --b .

# deliberately, on a quiet machine: store this run's speed ratios as the guard's baseline
bench-baseline: install
	$(BIN)/python bench/run_bench.py --update-baseline

clean:
	rm -rf $(VENV) build src/*.egg-info .pytest_cache

# NeuroSymLand. `make demo` and `make test` each set themselves up on a fresh machine.
SHELL := /bin/bash
# A fresh machine never reuses pip's cache, and the cache would hold a second copy of every wheel.
export PIP_NO_CACHE_DIR := 1
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
# MAVProxy (the independent MAVLink peer of the gateway tests) pulls in opencv-python and vtk,
# so it lives in its own venv, never in the runtime one.
MAVPROXY_VENV := .venv-mavproxy
TRAIN_VENV := .venv-train
PACKAGES := $(sort $(dir $(wildcard schemas/pyproject.toml engine/pyproject.toml services/*/pyproject.toml pipeline/pyproject.toml sim/pyproject.toml eval/pyproject.toml tools/pyproject.toml cli/pyproject.toml)))
# What `make install` puts into the venv: every package, editable, with the extras the tests use.
INSTALL_ARGS := $(foreach p,$(patsubst %/,%,$(PACKAGES)),-e '$(p)')
STAMP := $(VENV)/.installed
# The engine's C accelerator is rebuilt whenever its source changes (nsl_engine refuses a stale one).
TOPK_BUILT := $(VENV)/.topk-built
# The same for the schemas' C builder of column tables (nsl_schemas refuses a stale one too).
COLUMNS_BUILT := $(VENV)/.columns-built

.PHONY: install install-mavproxy install-train install-train-if-room test demo bench fuzz faults soak lint model clean help

help:
	@echo "make demo   - run the pipeline on a simulated scenario (sets itself up)"
	@echo "make test   - run the test suite (sets itself up)"
	@echo "make bench  - stage-wise latency, throughput and memory"
	@echo "make fuzz   - 100k mutated messages per type through decode and every stage (FUZZ_N=...)"
	@echo "make soak   - the all profile for 30 min with the camera at 2x the shipped rate: RSS, losses (SOAK_MIN=...)"
	@echo "make faults - kill / freeze each stage, cut / degrade the vehicle-ground link (root; about 10 min)"
	@echo "make lint   - ruff"
	@echo "make model  - train, export and quantize the segmenter (CPU, hours; needs torch)"

install: $(STAMP) $(TOPK_BUILT) $(COLUMNS_BUILT)

$(STAMP): constraints.txt $(addsuffix pyproject.toml,$(PACKAGES))
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found; install Python 3.11 or pass PYTHON=/path/to/python3.11" >&2; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PIP) install -q -c constraints.txt $(INSTALL_ARGS) pytest pytest-timeout hypothesis ruff onnx scipy
	touch $@

$(TOPK_BUILT): $(STAMP) engine/nsl_engine/_topk.c
	cd engine && ../$(PY) setup.py -q build_ext --inplace
	touch $@

$(COLUMNS_BUILT): $(STAMP) schemas/nsl_schemas/_columns.c
	cd schemas && ../$(PY) setup.py -q build_ext --inplace
	touch $@

$(MAVPROXY_VENV)/.installed: constraints-mavproxy.txt
	test -x $(MAVPROXY_VENV)/bin/python || $(PYTHON) -m venv $(MAVPROXY_VENV)
	$(MAVPROXY_VENV)/bin/pip install -q -c constraints-mavproxy.txt MAVProxy
	touch $@

install-mavproxy: $(MAVPROXY_VENV)/.installed

# The segmenter's training venv (torch, transformers): the tests dry-run the training scripts in it.
$(TRAIN_VENV)/.installed: constraints.txt constraints-train.txt services/segmenter/pyproject.toml sim/pyproject.toml schemas/pyproject.toml
	test -x $(TRAIN_VENV)/bin/python || $(PYTHON) -m venv $(TRAIN_VENV)
	$(TRAIN_VENV)/bin/python -m pip install -q --upgrade pip
	$(TRAIN_VENV)/bin/pip install -q -c constraints.txt -c constraints-train.txt -e schemas -e services/runtime -e sim -e 'services/segmenter[train]'
	touch $@

install-train: $(TRAIN_VENV)/.installed
	rm -f $(TRAIN_SKIPPED)

# CUDA torch is 7 GiB installed and about 11 GiB while pip unpacks it, and CI's disk varies (it once
# ran out there), so `make test` creates the training venv only where that much is free; otherwise
# it says so and the training tests skip with that reason. `make install-train` always creates it.
TRAIN_MIN_FREE_GIB ?= 14
TRAIN_SKIPPED := $(TRAIN_VENV).skipped
install-train-if-room:
	@free=$$(df -Pk . "$${TMPDIR:-/tmp}" | awk 'NR > 1 {print int($$4 / 1048576)}' | sort -n | head -1); \
	if [ -e $(TRAIN_VENV)/.installed ] || [ "$$free" -ge $(TRAIN_MIN_FREE_GIB) ]; then \
		$(MAKE) --no-print-directory install-train; \
	else \
		echo "not creating $(TRAIN_VENV): $$free GiB free on the disk, pip needs $(TRAIN_MIN_FREE_GIB) GiB for CUDA torch; the training tests skip (make install-train forces it)" | tee $(TRAIN_SKIPPED) >&2; \
	fi

test: install install-mavproxy install-train-if-room
	$(PY) -m pytest -q

demo: install
	$(VENV)/bin/nsl stack demo

fuzz: install
	mkdir -p out
	$(PY) tests/security/fuzz_stages.py --n $(or $(FUZZ_N),100000) --json out/fuzz.json

faults: install
	mkdir -p out
	$(PY) tests/faults/matrix.py --json out/faults.json

soak: install
	mkdir -p out
	$(PY) tests/faults/soak.py --minutes $(or $(SOAK_MIN),30) --json out/soak.json

bench: install
	$(VENV)/bin/nsl bench run

lint: install
	$(VENV)/bin/ruff check .

model: install install-train
	$(VENV)/bin/nsl model train
	$(VENV)/bin/nsl model export

clean:
	rm -rf $(VENV) $(MAVPROXY_VENV) $(TRAIN_VENV) $(TRAIN_SKIPPED) out .pytest_cache

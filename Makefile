# OVAL: every target creates the virtual environment first, so a fresh clone needs only python3 and make.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
DATASET ?= demo
PROPOSER ?= sparse
LIMIT ?=
ROOT ?=
DATA_ROOT ?= $(ROOT)
RUN_DIR ?=
RUN ?= runs/$(DATASET)-$(PROPOSER)
FAILED_ONLY ?=

FRAME_STEP ?=
MODELS ?=
LABEL_ARGS := --proposer $(PROPOSER) $(if $(LIMIT),--limit $(LIMIT)) $(if $(DATA_ROOT),--root $(DATA_ROOT)) \
	$(if $(RUN_DIR),--run-dir $(RUN_DIR)) $(if $(FRAME_STEP),--frame-step $(FRAME_STEP)) \
	$(if $(MODELS),--adapters real --models-config $(MODELS))

.PHONY: install label resume status golden-demo judge-ablation mix check-models bench docs test lint format clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	# torch and torchvision as a matching pair from this machine's disk (no download). PyPI's torchvision is built
	# against the CUDA build of torch, and segment-anything and ultralytics import it, so the CPU-only torch
	# 2.13.0 kept here cannot serve the export extra; this CUDA build runs on the CPU.
	$(BIN)/pip install torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -e '.[test]'
	touch $@

# Label Studio for the review round-trip tests: a server process with many pins of its own, so its own venv
# (sentry-sdk 3 crashes it at start).
LS_VENV ?= .venv-labelstudio
$(LS_VENV)/bin/.installed:
	$(PYTHON) -m venv $(LS_VENV)
	$(LS_VENV)/bin/pip install --upgrade pip
	$(LS_VENV)/bin/pip install 'label-studio==1.23.2' 'sentry-sdk<3'
	touch $@

# FiftyOne's own COCO importer reads `oval export coco` in the tests. Its database (MongoDB) cannot run here:
# fiftyone-db downloads it at run time, so the tests use the importer without a database (docs/reports.md).
FO_VENV ?= .venv-fiftyone
$(FO_VENV)/bin/.installed:
	$(PYTHON) -m venv $(FO_VENV)
	$(FO_VENV)/bin/pip install --upgrade pip
	$(FO_VENV)/bin/pip install 'fiftyone==1.22.1' 'pycocotools>=2.0.8'
	touch $@

# Debian's Chromium, for the tests that open OVAL's HTML pages as a reviewer would (tests/browser.py drives it
# with Playwright; Playwright's own browser download cannot reach its servers here).
CHROMIUM ?= /usr/bin/chromium
$(CHROMIUM):
	$$([ "$$(id -u)" = 0 ] || echo sudo) apt-get update -q
	DEBIAN_FRONTEND=noninteractive $$([ "$$(id -u)" = 0 ] || echo sudo) apt-get install -y -q chromium

install: $(BIN)/.installed $(LS_VENV)/bin/.installed $(FO_VENV)/bin/.installed $(CHROMIUM)

label: install
	$(BIN)/oval label $(DATASET) $(LABEL_ARGS)

# Continue a run from its run.json (RUN=runs/demo-sparse); FAILED_ONLY=1 retries only the failed records.
resume: install
	$(BIN)/oval resume $(RUN) $(if $(FAILED_ONLY),--failed-only)

status: install
	$(BIN)/oval status $(RUN)

GOLDEN ?= golden/demo
VARIANTS ?=

# The demo's golden set needs both demo runs; `oval label` on a finished run computes nothing.
golden-demo: install
	$(BIN)/oval label demo
	$(BIN)/oval label demo --proposer dense
	$(BIN)/oval golden demo --out $(GOLDEN)

judge-ablation: install
	test -f $(GOLDEN)/golden.csv || $(MAKE) golden-demo GOLDEN=$(GOLDEN)
	$(BIN)/oval report judge-ablation --golden $(GOLDEN) $(if $(VARIANTS),--variants $(VARIANTS)) \
		$(if $(MODELS),--adapters real --models-config $(MODELS))

RUNS ?= runs/demo-sparse
OUT ?= mixtures/demo
WEIGHTING ?= default

mix: install
	$(BIN)/oval mix $(RUNS) --out $(OUT) --weighting $(WEIGHTING)

check-models: install
	$(BIN)/oval check-models --config $(or $(MODELS),configs/models.example.yaml)

# OVAL's own costs against references measured in the same run; writes bench/results.{json,md}.
bench: install
	$(BIN)/oval label demo --proposer dense
	$(BIN)/python bench/run.py

# The generated references (configuration keys, table schemas, run-directory records) from the models.
docs: install
	$(BIN)/python -m oval.reference

test: install
	$(BIN)/pytest

lint: install
	$(BIN)/ruff check oval tests bench
	$(BIN)/ruff format --check oval tests bench

format: install
	$(BIN)/ruff format oval tests
	$(BIN)/ruff check --fix oval tests

clean:
	rm -rf runs data/demo golden/demo mixtures/demo

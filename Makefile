# samara: make demo | make test | make all [LOGS=dir] | make campaign | make smoke | make bench | make bench-check | make lint | make clean
#
# `make all` reprocesses every raw log in $(LOGS) into $(BUILD)/<flight>/ with one rule per
# stage. It is incremental: each artifact depends on its input, its stage's source module and
# a parameter stamp, so touching one raw log rebuilds only that flight's chain and changing one
# stage's parameters (e.g. `make all POSE_ARGS="--max-gap-frames 5"`) rebuilds only that stage
# and those after it. Every stage writes atomically, so `make -j` is safe.

SHELL := bash
.SHELLFLAGS := -eu -o pipefail -c
.DELETE_ON_ERROR:
.SECONDARY:
.SUFFIXES:

PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
SAMARA := $(VENV)/bin/samara
INSTALLED := $(VENV)/.installed

LOGS ?= sample_logs
BUILD ?= build
VEHICLE ?= $(LOGS)/vehicle.toml

INGEST_ARGS ?=
POSE_ARGS ?=
VELOCITY_ARGS ?=
FLAP_ARGS ?=
TRIM_ARGS ?=
SYSID_ARGS ?=

# raw logs: every marker file in $(LOGS) except the θ0 input logs beside them
RAW := $(sort $(filter-out %.inputs.csv,$(wildcard $(LOGS)/*.csv $(LOGS)/*.c3d $(LOGS)/*.trc $(LOGS)/*.mcap)))
FLIGHTS := $(basename $(notdir $(RAW)))
MODELS := $(foreach f,$(FLIGHTS),$(BUILD)/$(f)/model.json)

# a typo in LOGS fails at once with one line (not "Nothing to be done"); make itself exits 2
ifneq ($(filter all demo smoke,$(MAKECMDGOALS) $(if $(MAKECMDGOALS),,all)),)
ifeq ($(wildcard $(LOGS)/.),)
$(error LOGS=$(LOGS): no such folder)
endif
ifeq ($(RAW),)
$(error LOGS=$(LOGS): no raw logs (*.csv, *.c3d, *.trc, *.mcap) in that folder)
endif
endif

# stage tables on stdout only with `make all VERBOSE=1`; warnings and errors (stderr) always show
STAGE_OUT := $(if $(VERBOSE),,>/dev/null)

CORE := samara_cli/table.py samara_cli/errors.py samara_cli/atomic.py $(wildcard samara_cli/artifacts/*.py) samara_cli/commands/_common.py
FORMATS_SRC := $(wildcard samara_cli/formats/*.py) samara_cli/parallel.py samara_cli/ingest.py samara_cli/ingest_clock.py samara_cli/clock.py samara_cli/rigidingest.py samara_cli/input_delay.py samara_cli/vehicle.py
SYSID_SRC := $(wildcard samara_cli/sysid/*.py samara_cli/sysid/*.toml)

.PHONY: help install demo test smoke all campaign bench lint clean sample-logs bench-design bench-frequency bench-validate bench-steer bench-turn bench-cone bench-check
help:
	@sed -n '1,8p' Makefile

# -- install -------------------------------------------------------------------
$(VENV)/bin/python:
	$(PYTHON) -m venv $(VENV)

# the editable install is a plain path in a .pth file (setuptools' compat mode; the default
# mode, if a later setuptools drops it), not the import-hook finder, which costs every process
# ~15 ms of the 0.1 s `--help` budget; compileall writes the bytecode once, for shells that set
# PYTHONDONTWRITEBYTECODE
$(INSTALLED): pyproject.toml | $(VENV)/bin/python
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]' --config-settings editable_mode=compat || $(PY) -m pip install --quiet -e '.[dev]'
	$(PY) -m compileall -q samara_cli
	@touch $@

install: $(INSTALLED)

# -- parameter stamps: rewritten only when the arguments change --------------------
# `make -n` writes nothing: a stamp that would change becomes a rule whose recipe -n prints,
# so the plan still shows the stages the new arguments rebuild
DRY_RUN := $(findstring n,$(firstword -$(MAKEFLAGS)))
ifeq ($(DRY_RUN),n)
define stamp
$(if $(shell printf '%s\n' '$(2)' | cmp -s - $(BUILD)/.params/$(1) 2>/dev/null || echo changed),$(eval $(BUILD)/.params/$(1): .stamp-force ; mkdir -p $$(@D); printf '%s\n' '$(2)' > $$@))
endef
.PHONY: .stamp-force
.stamp-force: ;
else
define stamp
$(shell mkdir -p $(BUILD)/.params; f=$(BUILD)/.params/$(1); printf '%s\n' '$(2)' | cmp -s - $$f 2>/dev/null || printf '%s\n' '$(2)' > $$f)
endef
endif
ifneq ($(filter all demo smoke $(BUILD)/%,$(MAKECMDGOALS) $(if $(MAKECMDGOALS),,all)),)
$(call stamp,ingest,$(INGEST_ARGS))
$(call stamp,pose,$(POSE_ARGS))
$(call stamp,velocity,$(VELOCITY_ARGS))
$(call stamp,flap,$(FLAP_ARGS))
$(call stamp,trim,$(TRIM_ARGS))
$(call stamp,sysid,$(SYSID_ARGS))
endif
P := $(BUILD)/.params

# -- the pipeline, one rule per stage ----------------------------------------------
inputs_of = $(wildcard $(basename $(1)).inputs.csv)
# <flight>.args beside a log: extra ingest options for that flight (e.g. --input-delay 0.02)
args_file = $(wildcard $(basename $(1)).args)
args_of = $(if $(call args_file,$(1)),$(shell cat $(call args_file,$(1))))

define ingest_rule
$(BUILD)/$(basename $(notdir $(1)))/markers.parquet: $(1) $(call inputs_of,$(1)) $(call args_file,$(1)) $(VEHICLE) $(P)/ingest $(FORMATS_SRC) $(CORE) | $(INSTALLED)
	@mkdir -p $$(@D)
	$(STAGE_OUT) $(SAMARA) ingest $(1) $(if $(call inputs_of,$(1)),--inputs $(call inputs_of,$(1))) $(call args_of,$(1)) --vehicle $(VEHICLE) $(INGEST_ARGS) -o $$@
endef
$(foreach f,$(RAW),$(eval $(call ingest_rule,$(f))))

$(BUILD)/%/pose.parquet: $(BUILD)/%/markers.parquet $(VEHICLE) $(P)/pose samara_cli/pose.py samara_cli/posepair.py samara_cli/posewindow.py samara_cli/posequality.py samara_cli/posefit.py samara_cli/posefit_horn.py samara_cli/rigidpose.py samara_cli/consistency.py samara_cli/quaternion.py samara_cli/parallel.py samara_cli/vehicle.py samara_cli/ingest_inputs.py $(CORE) | $(INSTALLED)
	$(STAGE_OUT) $(SAMARA) pose $< --vehicle $(VEHICLE) $(POSE_ARGS) -o $@

$(BUILD)/%/kinematics.parquet: $(BUILD)/%/pose.parquet $(P)/velocity samara_cli/velocity.py samara_cli/pose.py samara_cli/posepair.py samara_cli/posewindow.py samara_cli/posequality.py samara_cli/posefit.py samara_cli/posefit_horn.py samara_cli/rigidpose.py samara_cli/consistency.py samara_cli/quaternion.py samara_cli/parallel.py samara_cli/ingest_inputs.py $(CORE) | $(INSTALLED)
	$(STAGE_OUT) $(SAMARA) velocity $< $(VELOCITY_ARGS) -o $@

$(BUILD)/%/revolutions.parquet: $(BUILD)/%/kinematics.parquet $(P)/flap samara_cli/flap.py samara_cli/flap_spline.py samara_cli/input_integrals.py samara_cli/bspline.py samara_cli/harmonics.py samara_cli/revmeans.py samara_cli/revsplit.py samara_cli/parallel.py samara_cli/ingest_inputs.py $(CORE) | $(INSTALLED)
	$(STAGE_OUT) $(SAMARA) flap $< $(FLAP_ARGS) -o $@

$(BUILD)/%/trim.parquet: $(BUILD)/%/revolutions.parquet $(P)/trim samara_cli/trim.py samara_cli/trim_steady.py samara_cli/trim_missing.py samara_cli/turn.py samara_cli/consistency.py samara_cli/ingest_inputs.py $(CORE) | $(INSTALLED)
	$(STAGE_OUT) $(SAMARA) trim $< $(TRIM_ARGS) -o $@

$(BUILD)/%/model.json: $(BUILD)/%/trim.parquet $(P)/sysid $(SYSID_SRC) $(CORE) | $(INSTALLED)
	$(STAGE_OUT) $(SAMARA) sysid $< $(SYSID_ARGS) -o $@

all: $(MODELS)

# the same run folders from one pool of worker processes (imports paid once per worker), incremental
campaign: $(INSTALLED)
	$(SAMARA) campaign $(LOGS) -o $(BUILD)

# -- the two commands of the README -------------------------------------------------
DEMO_LOG := $(firstword $(RAW))
demo: $(INSTALLED)
	@test -n "$(DEMO_LOG)" || { echo "no raw logs in $(LOGS)/"; exit 1; }
	$(MAKE) --no-print-directory -j2 all
	$(SAMARA) run $(DEMO_LOG) $(if $(call inputs_of,$(DEMO_LOG)),--inputs $(call inputs_of,$(DEMO_LOG))) $(call args_of,$(DEMO_LOG)) --vehicle $(VEHICLE) -o $(BUILD)/demo
	$(SAMARA) report $(BUILD)/demo
	@echo
	@echo "Every flight of $(LOGS)/ is in $(BUILD)/<flight>/; the demo report is $(BUILD)/demo/report.html"

test: $(INSTALLED)
	$(MAKE) --no-print-directory lint
	$(PY) -m pytest -n 2 tests
	$(MAKE) --no-print-directory smoke

# the whole pipeline on every sample log, checked against its truth file
smoke: $(INSTALLED)
	@failed=""; for f in $(RAW); do \
	  b=$${f%.*}; in=""; [ -f "$$b.inputs.csv" ] && in="--inputs $$b.inputs.csv"; \
	  [ -f "$$b.args" ] && in="$$in $$(cat $$b.args)"; \
	  echo "smoke: $$f"; \
	  $(SAMARA) run "$$f" $$in --vehicle $(VEHICLE) -o $(BUILD)/smoke/$$(basename $$b) --check "$$b.truth.json" --quiet \
	    || failed="$$failed $$f"; \
	done; \
	if [ -n "$$failed" ]; then echo "smoke: moved beyond tolerance:$$failed"; exit 1; fi; \
	echo "smoke: every sample log matches its truth"

sample-logs: $(INSTALLED)
	$(PY) -m samara_cli.simulate.samples $(LOGS)

# `make bench BENCH_ARGS="--only e2e" E2E_FLIGHTS=10`: one part, fewer Monte Carlo flights per case
BENCH_ARGS ?=
E2E_FLIGHTS ?= 100
# input design checked by Monte Carlo (benchmarks/bench_design.py -> results_design.json): with the
# whole bench, or alone with `make bench-design DESIGN_FLIGHTS=20`
DESIGN_FLIGHTS ?= 100
# the Monte Carlo of the later commands (each writes benchmarks/results_<name>.json with the source hash):
# with the whole bench, or one alone with `make bench-steer`, `make bench-validate`, `make bench-frequency`
FREQUENCY_FLIGHTS ?= 100
VALIDATE_CAMPAIGNS ?= 40
TURN_FLIGHTS ?= 40
TURN_PIPELINE_FLIGHTS ?= 30
bench: $(INSTALLED)
	SAMARA_E2E_FLIGHTS=$(E2E_FLIGHTS) $(PY) benchmarks/bench.py $(BENCH_ARGS)
	$(if $(BENCH_ARGS),,$(PY) benchmarks/bench_design.py --flights $(DESIGN_FLIGHTS))
	$(if $(BENCH_ARGS),,$(PY) benchmarks/bench_frequency.py --flights $(FREQUENCY_FLIGHTS))
	$(if $(BENCH_ARGS),,$(PY) benchmarks/bench_validate.py --campaigns $(VALIDATE_CAMPAIGNS))
	$(if $(BENCH_ARGS),,$(PY) benchmarks/bench_steer.py)
	$(if $(BENCH_ARGS),,$(PY) benchmarks/bench_turn_share.py --flights $(TURN_FLIGHTS) --pipeline-flights $(TURN_PIPELINE_FLIGHTS) --pipeline-cuts 60 600 1800)
	$(if $(BENCH_ARGS),,$(PY) benchmarks/bench_cone_omega.py)

bench-design: $(INSTALLED)
	$(PY) benchmarks/bench_design.py --flights $(DESIGN_FLIGHTS)

bench-frequency: $(INSTALLED)
	$(PY) benchmarks/bench_frequency.py --flights $(FREQUENCY_FLIGHTS)

bench-validate: $(INSTALLED)
	$(PY) benchmarks/bench_validate.py --campaigns $(VALIDATE_CAMPAIGNS)

bench-steer: $(INSTALLED)
	$(PY) benchmarks/bench_steer.py

# long quiet records, u a chord speed in a turn: coverage with and without its white share
bench-turn: $(INSTALLED)
	$(PY) benchmarks/bench_turn_share.py --flights $(TURN_FLIGHTS) --pipeline-flights $(TURN_PIPELINE_FLIGHTS) --pipeline-cuts 60 600 1800

# the per-revolution Omega of a wing on a tilted cone in a turn (deterministic, no Monte Carlo; ~10 s)
bench-cone: $(INSTALLED)
	$(PY) benchmarks/bench_cone_omega.py

# which benchmarks/results_*.json were measured on another samara_cli source (exit 1 if any)
bench-check: $(INSTALLED)
	$(PY) benchmarks/bench_check.py

# ruff, then mypy (its configuration, strict where the contract is typed: pyproject.toml [tool.mypy]).
lint: $(INSTALLED)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

clean:
	rm -rf $(BUILD) .pytest_cache .ruff_cache

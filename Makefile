# quadmppi pipeline. Two commands for a newcomer:  make report   and   make test
#
#   make report          dataset -> training -> evaluation -> report/index.html (only what is out of date)
#   make report FORCE=1  rerun every stage
#   make smoke           the same pipeline with tiny parameters into smoke/ (never touches report/)
#   make test            the test suite          make lint    ruff
#   make lock            recompile environment.lock from requirements.in (pip-tools)
#   make clean           remove artifacts of the full pipeline (data, models, results, build)

SHELL := /bin/bash
.DELETE_ON_ERROR:
.SUFFIXES:

PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

ifeq ($(FORCE),1)
MAKEFLAGS += -B
endif

# ---- profiles ------------------------------------------------------------------------------------
PROFILE ?= full
ifeq ($(PROFILE),smoke)
ART ?= smoke
OUT ?= smoke/report
DATA_EPISODES ?= 3
DATA_DRONES ?= 4
TRAIN_SECONDS ?= 4
ROLLOUT_ITERS ?= 20
EVAL_EPISODES ?= 2
EVAL_K ?= 64
EVAL_SECONDS ?= 1.5
EVAL_COMPILE ?= False
SWEEP_EPISODES ?= 0
PRESET_EPISODES ?= 2
VIDEO_FRAMES ?= 12
else
ART ?= .
OUT ?= report
DATA_EPISODES ?= 100
DATA_DRONES ?= 27
TRAIN_SECONDS ?= 60
ROLLOUT_ITERS ?= 400
EVAL_EPISODES ?= 100
EVAL_K ?= 512
EVAL_SECONDS ?= 0.0
EVAL_COMPILE ?= True
SWEEP_EPISODES ?= 10
PRESET_EPISODES ?= 20
VIDEO_FRAMES ?= 120
endif

DATA := $(ART)/data
MODELS := $(ART)/models
RESULTS := $(ART)/results
BUILD := $(ART)/build
RUN = $(ENVVARS) $(PY) -m quadmppi.pipeline
# glibc malloc settings for steady timings (DESIGN §7): no mmap/trim churn on the large tensors.
ENVVARS := MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=17179869184 MALLOC_TOP_PAD_=268435456
TIMINGS := --timings $(RESULTS)/timings.csv

PHYSICS := explicit pybullet pybullet-aero
LEARNED := mlp-paper mlp-residual
# What each stage's artifacts depend on (the runner quadmppi/pipeline.py and the benchmarks are not inputs).
Q := quadmppi
SIM_SRC := $(Q)/__init__.py $(Q)/assets/cf2x.urdf $(foreach d,core sim tasks data,$(wildcard $(Q)/$(d)/*.py)) \
	$(Q)/control/pid.py $(Q)/pipeline/params.py $(Q)/report/figures.py $(Q)/evaluation/demo.py
MODEL_SRC := $(SIM_SRC) $(wildcard $(Q)/models/*.py $(Q)/learning/*.py)
EVAL_SRC := $(MODEL_SRC) $(wildcard $(Q)/control/*.py $(Q)/evaluation/*.py)
REPORT_SRC := $(EVAL_SRC) $(wildcard $(Q)/report/*.py)

# A stage's parameters go into a stamp file whose time changes only when its text does,
# so changing a parameter reruns exactly the stages that use it.
define stamp
$(shell mkdir -p $(BUILD) && echo '$(2)' | cmp -s - $(BUILD)/$(1).params || echo '$(2)' > $(BUILD)/$(1).params)$(BUILD)/$(1).params
endef

# ---- environment ----------------------------------------------------------------------------------
$(STAMP): environment.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet -r environment.lock
	$(VENV)/bin/pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

.PHONY: venv test lint report smoke clean lock bench
venv: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -n 2 tests

lint: $(STAMP)
	$(VENV)/bin/ruff check quadmppi tests

lock: $(STAMP)
	$(VENV)/bin/pip-compile --strip-extras --no-emit-index-url --no-emit-find-links -q -o environment.lock requirements.in

bench: $(STAMP)
	$(PY) -m quadmppi.bench sim
	$(PY) -m quadmppi.bench mppi

# ---- 00: simulator ------------------------------------------------------------------------------------
P00 := -p results_dir $(RESULTS)
$(BUILD)/00_simulator.ipynb: notebooks/00_simulator.ipynb $(SIM_SRC) $(call stamp,00,$(P00)) | $(STAMP)
	$(RUN) $< $@ --html $(OUT)/00_simulator.html --stage 00_simulator $(TIMINGS) $(P00)

# ---- 01: datasets -----------------------------------------------------------------------------------
define DATA_RULE
P01_$(1) := -p physics $(1) -p n_episodes $(DATA_EPISODES) -p n_drones $(DATA_DRONES) -p data_dir $(DATA) \
	-p low_altitude_fraction $(if $(filter pybullet-aero,$(1)),0.5,0.0)
$(DATA)/$(1).parquet: notebooks/01_dataset.ipynb $(SIM_SRC) $$(call stamp,01-$(1),$$(P01_$(1))) | $(STAMP)
	$(RUN) $$< $(BUILD)/01_dataset-$(1).ipynb --html $(OUT)/01_dataset-$(1).html --stage 01_dataset-$(1) \
		$(TIMINGS) $$(P01_$(1))
endef
$(foreach p,$(PHYSICS),$(eval $(call DATA_RULE,$(p))))

# ---- 02: training -----------------------------------------------------------------------------------
define TRAIN_RULE
P02_$(1)_$(2) := -p physics $(1) -p model $(2) -p data_dir $(DATA) -p models_dir $(MODELS) \
	-p results_dir $(RESULTS) -p max_seconds $(TRAIN_SECONDS) -p rollout_iters $(ROLLOUT_ITERS)
$(MODELS)/$(1)-$(2).pt: notebooks/02_train.ipynb $(DATA)/$(1).parquet $(MODEL_SRC) $$(call stamp,02-$(1)-$(2),$$(P02_$(1)_$(2))) | $(STAMP)
	$(RUN) $$< $(BUILD)/02_train-$(1)-$(2).ipynb --html $(OUT)/02_train-$(1)-$(2).html \
		--stage 02_train-$(1)-$(2) $(TIMINGS) $$(P02_$(1)_$(2))
endef
$(foreach p,$(PHYSICS),$(foreach m,$(LEARNED),$(eval $(call TRAIN_RULE,$(p),$(m)))))
CHECKPOINTS := $(foreach p,$(PHYSICS),$(foreach m,$(LEARNED),$(MODELS)/$(p)-$(m).pt))

# ---- 03: evaluation ---------------------------------------------------------------------------------
P03 := -p n_episodes $(EVAL_EPISODES) -p preset_episodes $(PRESET_EPISODES) -p K $(EVAL_K) -p sweep_episodes $(SWEEP_EPISODES) \
	-p max_duration_s $(EVAL_SECONDS) -p compile $(EVAL_COMPILE) \
	-p data_dir $(DATA) -p models_dir $(MODELS) -p results_dir $(RESULTS)
$(RESULTS)/table1.csv: notebooks/03_evaluate.ipynb $(CHECKPOINTS) $(EVAL_SRC) $(call stamp,03,$(P03)) | $(STAMP)
	$(RUN) $< $(BUILD)/03_evaluate.ipynb --html $(OUT)/03_evaluate.html --stage 03_evaluate $(TIMINGS) $(P03)

# ---- 04: report ---------------------------------------------------------------------------------------
P04 := -p data_dir $(DATA) -p models_dir $(MODELS) -p results_dir $(RESULTS) -p report_dir $(OUT) \
	-p video_frames $(VIDEO_FRAMES) -p profile $(PROFILE)
$(OUT)/index.html: notebooks/04_report.ipynb $(RESULTS)/table1.csv $(BUILD)/00_simulator.ipynb $(REPORT_SRC) \
		$(call stamp,04,$(P04)) | $(STAMP)
	$(RUN) $< $(BUILD)/04_report.ipynb --html $@ --stage 04_report $(TIMINGS) $(P04)

report: $(OUT)/index.html
	@echo "report written to $(OUT)/index.html"

smoke: $(STAMP)
	@rm -rf smoke
	$(MAKE) --no-print-directory PROFILE=smoke report

clean:
	rm -rf data models results build smoke

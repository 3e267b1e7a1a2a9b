# quadmppi pipeline. Two commands for a newcomer:  make report   and   make test
#
#   make report          dataset -> training -> evaluation -> report/index.html (only what is out of date)
#   make report FORCE=1  rerun every stage          make report JOBS=1  one stage at a time (default 2)
#   make smoke           the same pipeline with tiny parameters into smoke/ (never touches report/)
#   make verify          run the smoke stages up to table1 twice from scratch; fail if their artifacts differ
#   make test            the test suite          make lint    ruff
#   make tune            search MPPI's settings (Ray Tune + Optuna) into experiments/recorded/searched/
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
# Stages that do not need each other's outputs run side by side, JOBS at a time (JOBS=1: one after the
# other; the numbers are the same either way: each stage's threads are fixed, core/threads.py).
JOBS ?= 2
MAKEFLAGS += -j$(JOBS)

# ---- profiles ------------------------------------------------------------------------------------
PROFILE ?= full
ifeq ($(PROFILE),smoke)
ART ?= smoke
OUT ?= smoke/report
DATA_EPISODES ?= 3
DATA_DRONES ?= 4
TRAIN_EPOCHS ?= 2
ROLLOUT_ITERS ?= 20
EVAL_EPISODES ?= 2
EVAL_K ?= 64
EVAL_SECONDS ?= 1.5
EVAL_COMPILE ?= False
SWEEP_EPISODES ?= 0
PRESET_EPISODES ?= 2
PLAIN_EPISODES ?= 1
GEN_EPISODES ?= 4
SLOW_EPISODES ?= 3
VIDEO_FRAMES ?= 12
REAL_PER_FAMILY ?= 1
REAL_PAPER_EPOCHS ?= 1
REAL_RESIDUAL_EPOCHS ?= 1
REAL_ROLLOUT_ITERS ?= 5
REAL_BOOT ?= 5
CLOSED_BOOT ?= 5
CLOSED_K ?= 64
else
ART ?= .
OUT ?= report
DATA_EPISODES ?= 100
DATA_DRONES ?= 27
# one-step epochs per training, 0: each model's default (TrainConfig.default: mlp-paper 12, mlp-residual 30,
# what each got on an idle machine); training is bounded by epochs and iterations, never by the clock
TRAIN_EPOCHS ?= 0
ROLLOUT_ITERS ?= 400
EVAL_EPISODES ?= 100
EVAL_K ?= 512
EVAL_SECONDS ?= 0.0
EVAL_COMPILE ?= True
SWEEP_EPISODES ?= 10
PRESET_EPISODES ?= 20
# rows flown with the paper's plain MPPI, and the report half of the generalisation set (docs/design.md)
PLAIN_EPISODES ?= 20
GEN_EPISODES ?= 50
SLOW_EPISODES ?= 30
VIDEO_FRAMES ?= 120
# notebook 05 (real flights): flights per family (0: all), epochs, rollout steps, bootstrap resamples
REAL_PER_FAMILY ?= 0
REAL_PAPER_EPOCHS ?= 12
REAL_RESIDUAL_EPOCHS ?= 30
REAL_ROLLOUT_ITERS ?= 300
REAL_BOOT ?= 200
# notebook 06 (real flights in closed loop): bootstrap resamples of the calibration, MPPI's K
CLOSED_BOOT ?= 100
CLOSED_K ?= 512
endif

DATA := $(ART)/data
MODELS := $(ART)/models
RESULTS := $(ART)/results
BUILD := $(ART)/build
RUN = $(ENVVARS) $(PY) -m quadmppi.pipeline
# glibc malloc settings for steady timings (docs/decisions.md): no mmap/trim churn on the large tensors.
# OMP_WAIT_POLICY=PASSIVE: OpenMP's idle threads sleep instead of spinning, so a stage does not slow
# down ~40x when another process holds one of its cores. QUADMPPI_THREADS (make QUADMPPI_THREADS=1)
# sets torch's thread count; unset, the stages whose numbers are reported use RESULT_THREADS = 2 on every
# machine and the benchmarks the cores this process may use (core/threads.py).
OMP_WAIT_POLICY ?= PASSIVE
ENVVARS := MALLOC_MMAP_THRESHOLD_=4294967296 MALLOC_TRIM_THRESHOLD_=17179869184 MALLOC_TOP_PAD_=268435456 \
	OMP_WAIT_POLICY=$(OMP_WAIT_POLICY) $(if $(QUADMPPI_THREADS),QUADMPPI_THREADS=$(QUADMPPI_THREADS))
TIMINGS := --timings $(RESULTS)/timings.csv
# Runs a command with the SIMD pins (AVX2 kernels on any x86-64 CPU, quadmppi/core/isa.py); the stage runner
# sets them itself for each notebook's kernel.
PINNED = $(PY) -m quadmppi.core.isa

# The physics and learned-model names come from the registries (quadmppi/sim/physics.py, models/learned.py),
# read as text so that no environment is needed to parse this file; `make names` prints them (a test
# checks them against the Python registries).
PHYSICS := $(shell grep -oE '^ +Physics."[a-z0-9-]+"' quadmppi/sim/physics.py | cut -d'"' -f2)
LEARNED := $(shell grep -oE '^LEARNED_MODELS = .*' quadmppi/models/learned.py | grep -oE '"[a-z0-9-]+"' | tr -d '"')
# `make report STAGED=1` adds the staged worlds (quadmppi/sim/physics.py STAGED_PHYSICS, written `Physics(name=`;
# none today) to every stage: their datasets, trainings (learning.training.recipe) and Table 1 rows.
STAGED_NAMES := $(shell grep -oE '^ +Physics.name="[a-z0-9-]+"' quadmppi/sim/physics.py | cut -d'"' -f2)
STAGED ?= 0
ifeq ($(STAGED),1)
PHYSICS += $(STAGED_NAMES)
endif
# What each stage's artifacts depend on (the runner quadmppi/pipeline.py and the benchmarks are not inputs).
Q := quadmppi
SIM_SRC := $(Q)/__init__.py $(Q)/assets/cf2x.urdf $(foreach d,core sim tasks data,$(wildcard $(Q)/$(d)/*.py)) \
	$(Q)/control/pid.py $(Q)/pipeline/params.py $(Q)/report/figures.py $(Q)/evaluation/demo.py
MODEL_SRC := $(SIM_SRC) $(wildcard $(Q)/models/*.py $(Q)/learning/*.py)
# notebook 06's driver, evaluation/closed_loop.py, is no input of the evaluation (evaluation.cache.NOT_EVALUATED)
EVAL_SRC := $(MODEL_SRC) $(filter-out $(Q)/evaluation/closed_loop.py,$(wildcard $(Q)/control/*.py $(Q)/evaluation/*.py))
REPORT_SRC := $(EVAL_SRC) $(wildcard $(Q)/report/*.py)

# A stage's Make target is its completion stamp $(BUILD)/<stage>.done, which the runner (--done)
# removes when the stage starts and writes as its very last step (after the notebook ran to the end
# and its HTML was rendered), holding the stage, its parameters and the sha256 of its outputs
# (quadmppi/pipeline/stamps.py). A notebook writes its outputs part-way through, so a stage killed
# anywhere leaves no stamp and reruns; downstream stages depend on the upstream stamps. The
# --artifact files must exist for the stamp to be written, and a stage whose output was deleted
# reruns ($(call need,FILES) adds the phony .FORCE when one of FILES is missing).
need = $(if $(strip $(foreach f,$(1),$(if $(wildcard $(f)),,x))),.FORCE)
artifacts = $(foreach f,$(1),--artifact $(f))
comma := ,
space := $(subst ,, )
.PHONY: .FORCE
.FORCE:

# A stage's parameters go into a stamp file whose time changes only when its text does,
# so changing a parameter reruns exactly the stages that use it. Goals that build no stage (make names,
# make test, make lint, ...) leave the stamp files alone: `make names STAGED=1` must not make the next
# `make report` rerun notebook 03 (tests/test_registry.py checks it).
NO_STAGE_GOALS := names venv test lint lock clean check-report bench bench-cuda lab
ifneq ($(MAKECMDGOALS),)
ifeq ($(filter-out $(NO_STAGE_GOALS),$(MAKECMDGOALS)),)
STAMPS_READ_ONLY := 1
endif
endif
ifeq ($(STAMPS_READ_ONLY),1)
stamp = $(BUILD)/$(1).params
else
define stamp
$(shell mkdir -p $(BUILD) && echo '$(2)' | cmp -s - $(BUILD)/$(1).params || echo '$(2)' > $(BUILD)/$(1).params)$(BUILD)/$(1).params
endef
endif

# ---- environment ----------------------------------------------------------------------------------
$(STAMP): environment.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet -r environment.lock || { printf '%s\n' \
		"pip install -r environment.lock failed. If torch 2.13.0+cpu was not found: that wheel comes from" \
		"the PyTorch CPU index, not PyPI. Install it from there, then rerun make (README: 'Troubleshooting: the torch wheel'):" \
		"  $(VENV)/bin/pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu" >&2; exit 1; }
	$(VENV)/bin/pip install --quiet --no-deps --no-build-isolation -e .
	touch $@

.PHONY: venv test lint report smoke verify clean lock bench bench-cuda names check-report lab tune
names:
	@echo "physics: $(PHYSICS)"
	@echo "learned: $(LEARNED)"

venv: $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -n 2 tests experiments

lint: $(STAMP)
	$(VENV)/bin/ruff check quadmppi tests notebooks experiments

lock: $(STAMP)
	$(VENV)/bin/pip install --quiet pip-tools
	$(VENV)/bin/pip-compile --strip-extras --no-emit-index-url --no-emit-find-links -q -o environment.lock requirements.in

# Benchmarks run on an otherwise idle machine with OpenMP's spinning workers (BENCH_OMP_WAIT_POLICY): with
# PASSIVE each parallel region waits for its sleeping threads to wake, and the MLP MPPI step at E = 1 takes
# 11–14 ms instead of 7.2 (measured side by side, docs/decisions.md).
BENCH_OMP_WAIT_POLICY ?= ACTIVE
bench: $(STAMP)
	$(ENVVARS) OMP_WAIT_POLICY=$(BENCH_OMP_WAIT_POLICY) $(PY) -m quadmppi.bench sim
	$(ENVVARS) OMP_WAIT_POLICY=$(BENCH_OMP_WAIT_POLICY) $(PY) -m quadmppi.bench mppi --out experiments/recorded/bench_mppi.csv

# The GPU benchmark (docs/operations.md, 'GPU'): our MPPI (CUDA graphs) beside pytorch_mppi eager and compiled on
# one GPU, K 1k…65k × T 30/50, E 1/100; needs a CUDA build of torch (the lock's is CPU-only). Bounded to 9 minutes.
bench-cuda: $(STAMP)
	$(ENVVARS) OMP_WAIT_POLICY=$(BENCH_OMP_WAIT_POLICY) timeout 540 $(PY) -m quadmppi.bench mppi --grid cuda --device cuda --repeats 10 \
		--out experiments/recorded/bench_mppi_cuda.csv

# ---- 00: simulator ------------------------------------------------------------------------------------
P00 := -p results_dir $(RESULTS)
$(BUILD)/00_simulator.done: notebooks/00_simulator.ipynb $(SIM_SRC) $(call stamp,00,$(P00)) \
		$(call need,$(BUILD)/00_simulator.ipynb $(OUT)/00_simulator.html) | $(STAMP)
	$(RUN) $< $(BUILD)/00_simulator.ipynb --html $(OUT)/00_simulator.html --stage 00_simulator $(TIMINGS) \
		--done $@ $(P00)

# Where the datasets' episodes and the evaluation's setups run (docs/operations.md, 'Running on a cluster (Ray)'):
# `make report EXECUTOR=ray` on a local Ray, plus RAY_ADDRESS=host:port for a running cluster, or EXECUTOR=serial;
# passed as notebooks 01 and 03's parameter `executor` (unset: the notebooks' default, forked worker processes).
# Not part of the stages' stamps: the numbers are the same either way.
EXECUTOR ?=
RAY_ADDRESS ?=
P_EXEC := $(if $(EXECUTOR),-p executor $(EXECUTOR))
RAY_ENV := $(if $(RAY_ADDRESS),RAY_ADDRESS=$(RAY_ADDRESS))

# ---- 01: datasets -----------------------------------------------------------------------------------
define DATA_RULE
P01_$(1) := -p physics $(1) -p n_episodes $(DATA_EPISODES) -p n_drones $(DATA_DRONES) -p data_dir $(DATA)
A01_$(1) := $(DATA)/$(1).parquet $(DATA)/$(1).json
$(BUILD)/01_dataset-$(1).done: notebooks/01_dataset.ipynb $(SIM_SRC) $$(call stamp,01-$(1),$$(P01_$(1))) \
		$$(call need,$$(A01_$(1)) $(OUT)/01_dataset-$(1).html) | $(STAMP)
	$$(RAY_ENV) $(RUN) $$< $(BUILD)/01_dataset-$(1).ipynb --html $(OUT)/01_dataset-$(1).html --stage 01_dataset-$(1) \
		$(TIMINGS) --done $$@ $$(call artifacts,$$(A01_$(1))) $$(P01_$(1)) $$(P_EXEC)
endef
$(foreach p,$(PHYSICS),$(eval $(call DATA_RULE,$(p))))

# ---- 02: training -----------------------------------------------------------------------------------
define TRAIN_RULE
P02_$(1)_$(2) := -p physics $(1) -p model $(2) -p data_dir $(DATA) -p models_dir $(MODELS) \
	-p results_dir $(RESULTS) -p epochs $(TRAIN_EPOCHS) -p rollout_iters $(ROLLOUT_ITERS)
A02_$(1)_$(2) := $(MODELS)/$(1)-$(2).pt $(RESULTS)/prediction/$(1)-$(2).csv $(RESULTS)/prediction/$(1)-$(2)-mse.csv
$(BUILD)/02_train-$(1)-$(2).done: notebooks/02_train.ipynb $(BUILD)/01_dataset-$(1).done $(MODEL_SRC) \
		$$(call stamp,02-$(1)-$(2),$$(P02_$(1)_$(2))) $$(call need,$$(A02_$(1)_$(2)) $(OUT)/02_train-$(1)-$(2).html) \
		| $(STAMP)
	$(RUN) $$< $(BUILD)/02_train-$(1)-$(2).ipynb --html $(OUT)/02_train-$(1)-$(2).html \
		--stage 02_train-$(1)-$(2) $(TIMINGS) --done $$@ $$(call artifacts,$$(A02_$(1)_$(2))) $$(P02_$(1)_$(2))
endef
$(foreach p,$(PHYSICS),$(foreach m,$(LEARNED),$(eval $(call TRAIN_RULE,$(p),$(m)))))
CHECKPOINTS := $(foreach p,$(PHYSICS),$(foreach m,$(LEARNED),$(MODELS)/$(p)-$(m).pt))
TRAINED := $(foreach p,$(PHYSICS),$(foreach m,$(LEARNED),$(BUILD)/02_train-$(p)-$(m).done))

# ---- 01 and 02 for notebook 06: the calibrated world's dataset and the mlp-residual trained on it ---------------------
# MPPI flies that network on the real held-out setpoint streams (notebook 06's row mppi-sim-residual). `nanobench` is
# no Table 1 world: its two stages feed notebook 06 only (with STAGED=1 the staged worlds' rules above hold them).
CLOSED_WORLD := nanobench
CLOSED_MODEL := mlp-residual
ifeq ($(filter $(CLOSED_WORLD),$(PHYSICS)),)
$(eval $(call DATA_RULE,$(CLOSED_WORLD)))
$(eval $(call TRAIN_RULE,$(CLOSED_WORLD),$(CLOSED_MODEL)))
endif
CLOSED_TRAINED := $(BUILD)/02_train-$(CLOSED_WORLD)-$(CLOSED_MODEL).done

# ---- 03: evaluation ---------------------------------------------------------------------------------
P03 := -p n_episodes $(EVAL_EPISODES) -p preset_episodes $(PRESET_EPISODES) -p K $(EVAL_K) -p sweep_episodes $(SWEEP_EPISODES) \
	-p max_duration_s $(EVAL_SECONDS) -p compile $(EVAL_COMPILE) -p plain_episodes $(PLAIN_EPISODES) \
	-p gen_episodes $(GEN_EPISODES) -p slow_episodes $(SLOW_EPISODES) -p data_dir $(DATA) -p models_dir $(MODELS) -p results_dir $(RESULTS)
# `make PHYSICS="explicit"` restricts every stage to those physics (make verify does); the evaluation
# is then told the list (by default it evaluates every registered physics), as with STAGED=1.
ifneq ($(filter command line,$(origin PHYSICS))$(filter 1,$(STAGED)),)
P03 += -p physics "[$(subst $(space),$(comma),$(patsubst %,'%',$(PHYSICS)))]"
endif
A03 := $(RESULTS)/table1.csv $(RESULTS)/table1_extra.csv $(RESULTS)/episodes.parquet $(RESULTS)/eval_timings.csv \
	$(RESULTS)/sweep.csv $(RESULTS)/table1_plain.csv $(RESULTS)/gen_table.csv $(RESULTS)/gen_families.csv \
	$(RESULTS)/gen_episodes.parquet $(RESULTS)/plain_episodes.parquet $(RESULTS)/actuators.csv \
	$(RESULTS)/slow_table.csv $(RESULTS)/slow_episodes.parquet
# The committed search results (make tune) are flown as Table 1's "searched" rows: a new one reruns the evaluation.
SEARCHED := $(wildcard experiments/recorded/searched/*.json)
# What the report reads but `make report` does not rebuild (benchmarks, the search, frozen experiment tables;
# experiments/recorded/README.md gives each file's provenance): notebook 04 reruns when one of them changes.
RECORDED := $(shell find experiments/recorded -type f 2>/dev/null | sort)
$(BUILD)/03_evaluate.done: notebooks/03_evaluate.ipynb $(TRAINED) $(EVAL_SRC) $(SEARCHED) $(call stamp,03,$(P03)) \
		$(call need,$(A03) $(OUT)/03_evaluate.html) | $(STAMP)
	$(RAY_ENV) $(RUN) $< $(BUILD)/03_evaluate.ipynb --html $(OUT)/03_evaluate.html \
		--stage 03_evaluate $(TIMINGS) --done $@ $(call artifacts,$(A03)) $(P03) $(P_EXEC)

# ---- 04: report ---------------------------------------------------------------------------------------
P04 := -p data_dir $(DATA) -p models_dir $(MODELS) -p results_dir $(RESULTS) -p report_dir $(OUT) \
	-p video_frames $(VIDEO_FRAMES) -p profile $(PROFILE)
$(BUILD)/04_report.done: notebooks/04_report.ipynb $(BUILD)/03_evaluate.done $(BUILD)/00_simulator.done \
		$(BUILD)/05_real_flights.done $(BUILD)/06_closed_loop.done $(REPORT_SRC) $(RECORDED) \
		$(call stamp,04,$(P04)) $(call need,$(OUT)/index.html) | $(STAMP)
	$(RUN) $< $(BUILD)/04_report.ipynb --html $(OUT)/index.html --stage 04_report $(TIMINGS) --done $@ $(P04)

# ---- 05: real flights (NanoBench subset shipped in quadmppi/real/data; nothing is downloaded) ------------------
REAL_SRC := $(MODEL_SRC) $(wildcard $(Q)/real/*.py $(Q)/real/data/*) $(Q)/report/real.py
P05 := -p per_family $(REAL_PER_FAMILY) -p paper_epochs $(REAL_PAPER_EPOCHS) -p residual_epochs $(REAL_RESIDUAL_EPOCHS) \
	-p rollout_iters $(REAL_ROLLOUT_ITERS) -p n_boot $(REAL_BOOT) -p results_dir $(RESULTS)
A05 := $(foreach f,split fitted_params fit_grid prediction_error vertical_acc_rmse replay training_history targets,\
	$(RESULTS)/real/$(f).csv) $(RESULTS)/real/residual.pt
$(BUILD)/05_real_flights.done: notebooks/05_real_flights.ipynb $(REAL_SRC) $(call stamp,05,$(P05)) \
		$(call need,$(A05) $(OUT)/05_real_flights.html) | $(STAMP)
	$(RUN) $< $(BUILD)/05_real_flights.ipynb --html $(OUT)/05_real_flights.html --stage 05_real_flights $(TIMINGS) \
		--done $@ $(call artifacts,$(A05)) $(P05)

# ---- 06: real flights in closed loop (the nanobench world calibrated on the training flights, the replay check,
# MPPI on the held-out setpoint streams, also with notebook 05's models of the real flights and the network notebook
# 02 trained in nanobench; quadmppi/evaluation/closed_loop.py)
CLOSED_SRC := $(REAL_SRC) $(wildcard $(Q)/control/*.py) $(Q)/evaluation/closed_loop.py $(Q)/evaluation/stats.py \
	$(Q)/report/closed_loop.py
P06 := -p per_family $(REAL_PER_FAMILY) -p n_boot $(CLOSED_BOOT) -p K $(CLOSED_K) -p models_dir $(MODELS) -p data_dir $(DATA) \
	-p results_dir $(RESULTS)
A06 := $(foreach f,calibration calibration_scores replay_metrics replay_check mppi_metrics mppi_paired smooth_metrics \
	smooth_paired model_response trace,\
	$(RESULTS)/closed_loop/$(f).csv)
$(BUILD)/06_closed_loop.done: notebooks/06_closed_loop.ipynb $(BUILD)/05_real_flights.done $(CLOSED_TRAINED) \
		$(CLOSED_SRC) \
		$(call stamp,06,$(P06)) \
		$(call need,$(A06) $(OUT)/06_closed_loop.html) | $(STAMP)
	$(RUN) $< $(BUILD)/06_closed_loop.ipynb --html $(OUT)/06_closed_loop.html --stage 06_closed_loop $(TIMINGS) \
		--done $@ $(call artifacts,$(A06)) $(P06)

# ---- MPPI tuned by search (docs/operations.md, 'Tuning MPPI (`make tune`)'): not part of `make report`, which
# flies the committed results.
# Each TUNE_TARGETS entry physics:model is searched on the tuning task set (seed 54321) with Ray Tune + Optuna,
# K·T ≤ TUNE_BUDGET (8192 = the hand-tuned K 512 × T 16: no more work per step), into experiments/recorded/searched/.
TUNE_TARGETS ?= pybullet-aero:mlp-residual
TUNE_TRIALS ?= 32
TUNE_EPISODES ?= 100
TUNE_BUDGET ?= 8192
# episode length cap of a trial (s; 0: whole trajectories, as the evaluation flies them). Whole trajectories,
# because a search capped at 4 s tunes only the start from hover and loses on the whole evaluation episodes.
TUNE_SECONDS ?= 0
# the Q preset whose blocks the search scales; Table 1 pairs the searched row with it. The committed search
# (experiments/recorded/searched/) is these defaults: 32 trials × 100 whole tuning episodes around "hand-tuned"
TUNE_BASE ?= hand-tuned
# the objective's robustness: the share of worst tuning episodes left out of its mean (5 %: the 3 tuning
# episodes that crash under almost every setting do not decide the search), and the crash rate above which a
# trial is penalised (1: none — a limit judged on ASHA's partial rungs stops the hand-tuned trial; docs/decisions.md)
TUNE_TRIM ?= 0.05
TUNE_MAX_CRASH ?= 1
# the space around the hand-tuned point: K, T, σ, ESS and Q's block factors (quadmppi.tune --help)
TUNE_SPACE ?= --k-choices 256,512 --t-range 10 16 --sigma-range 0.004 0.015 --ess-range 10 40 --q-range 0.5 2
tune: $(TRAINED) | $(STAMP)
	@set -e; for t in $(TUNE_TARGETS); do \
		prev=experiments/recorded/searched/$${t%%:*}-$${t#*:}.json; start=; \
		if [ -f $$prev ]; then start="--start-from $$prev"; fi; \
		$(ENVVARS) $(PINNED) $(PY) -m quadmppi.tune --physics $${t%%:*} --model $${t#*:} --trials $(TUNE_TRIALS) $$start \
			--episodes $(TUNE_EPISODES) --seconds $(TUNE_SECONDS) --budget $(TUNE_BUDGET) --base $(TUNE_BASE) \
			--trim $(TUNE_TRIM) --max-crash-rate $(TUNE_MAX_CRASH) $(TUNE_SPACE) \
			--models-dir $(MODELS) \
			--data-dir $(DATA) \
			--out-dir experiments/recorded/searched; done

report: $(BUILD)/04_report.done $(BUILD)/05_real_flights.done $(BUILD)/06_closed_loop.done
	@echo "report written to $(OUT)/index.html"

smoke: $(STAMP)
	@rm -rf smoke
	$(MAKE) --no-print-directory PROFILE=smoke report

# Two from-scratch runs of the smoke stages up to table1 (one physics) into temporary folders; exits 1
# and prints the first difference when the dataset, a checkpoint or table1.csv differ.
VERIFY_PHYSICS ?= explicit
verify: $(STAMP)
	$(PY) -m quadmppi.pipeline.verify --physics "$(VERIFY_PHYSICS)"

# The rendered page and every appendix page it links (appendix-*.html): first the static check
# (quadmppi/report/check.py: tables, images, links, network, sections, and the paper's content rules of
# quadmppi/report/content_checks.py: size, no development history, numbered figure/table captions, no
# None/nan, a conclusion per section, one source per number), then headless Chromium
# (quadmppi/report/browser.py): fails on console errors, images that do not decode, requests leaving the
# page's folder, missing sections and pages over 3 MB (main) / 6 MB (appendix); saves screenshots of each
# page. `make check-report PROFILE=smoke` checks smoke/report/index.html. Installs Debian's chromium when
# /usr/bin/chromium is missing.
REPORT_PAGE ?= $(OUT)/index.html
SCREENSHOTS ?= $(BUILD)/screenshots
check-report: $(STAMP)
	$(PY) -m quadmppi.report check $(REPORT_PAGE)
	@test -x /usr/bin/chromium || { echo "/usr/bin/chromium is missing: installing Debian's chromium"; \
		apt-get update -qq && apt-get install -y -qq chromium; } || { printf '%s\n' \
		"apt-get could not install chromium (it needs root and Debian's package index). Install it yourself," \
		"  sudo apt-get install -y chromium" "then rerun: make check-report" >&2; exit 1; }
	$(PY) -m quadmppi.report.browser $(REPORT_PAGE) --appendices --screenshots $(SCREENSHOTS)

# JupyterLab on notebooks/ with the project's environment (docs/operations.md, 'JupyterLab').
# Its python3 kernel (build/jupyter, found first through JUPYTER_PATH) is the .venv's ipykernel started in
# the repository root, as papermill runs the stages, so the parameters' relative paths (data, results)
# mean the same; the kernels get the stages' environment variables ($(ENVVARS)) and SIMD pins ($(PINNED)). As root
# it adds --allow-root.
LAB_KERNEL := build/jupyter/kernels/python3
LAB_ARGS ?=
lab: $(STAMP)
	@$(PY) -c 'import json, os; os.makedirs("$(LAB_KERNEL)", exist_ok=True); json.dump({"display_name": \
		"Python 3 (quadmppi)", "language": "python", "argv": [os.path.abspath("$(PY)"), "-m", "ipykernel_launcher", \
		"-f", "{connection_file}", "--IPKernelApp.exec_lines=import os; os.chdir(%r)" % os.getcwd()]}, \
		open("$(LAB_KERNEL)/kernel.json", "w"), indent=1)'
	JUPYTER_PATH=$(CURDIR)/build/jupyter $(ENVVARS) $(PINNED) $(PY) -m jupyter lab --notebook-dir=notebooks \
		$(if $(filter 0,$(shell id -u)),--allow-root) $(LAB_ARGS)

clean:
	rm -rf data models results build smoke

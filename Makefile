# drivelab: the verbs users type. `make help` lists them.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# CPU build by default (it lies on this machine's disk); GPU users: make setup TORCH="torch==2.13.0 --index-url ..."
TORCH ?= torch==2.13.0
SCALE ?= small
SWEEP ?= example
STUDY ?= tex_table4
# the experiment `make train` runs (empty: drivelab's own default, the CNN + MLP model)
EXPERIMENT ?= tex_drive
CKPT ?=
AGENT ?= checkpoint
ARGS ?=
PLUGINS := $(wildcard plugins/*/pyproject.toml)
# the test tiers run in pytest-xdist workers, one per core up to 4 (TEST_WORKERS=1: one
# process; many tests start 2 processes of their own, collection workers, DDP ranks, joblib
# jobs, so more workers than cores only oversubscribe). worksteal: a worker that is done
# takes tests queued for the other (the suite's longest tests are minutes; static
# distributions left one core idle at the end). --durations: the slowest tests end the log.
# Each worker, and each command it starts, runs torch on one thread (drivelab.testing), and
# tests run a command in the worker itself (the run_here fixture) unless the test is about
# the process: a fresh interpreter spends 5-9 s importing torch and Lightning. `make test`
# sets DRIVELAB_CPUS=1: the commands its tests start default to one evaluation or
# collection worker and one joblib job (no extra interpreters; the workers are the
# parallelism); the tests of parallel paths ask for 2 themselves.
# A single test (python -m pytest path::test) runs in one process: no -n in addopts.
TEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); echo $$(( n < 4 ? n : 4 )))
PYTEST_ARGS ?= -n $(TEST_WORKERS) --dist worksteal --durations=25
# drivelab's extras `make setup` installs: dev tools, the SLURM and Ray launchers, Optuna
# (docs/scaling.md; EXTRAS=dev for the dev tools alone)
EXTRAS ?= dev,slurm,ray,tune,bench

.PHONY: help setup test test-slow test-all lint format train train-only dagger dagger-study rl collect evaluate robustness openloop raters plugins sweep ablation routing sweep-k2k3 sweep-batching sweep-noise oxav-vocab oxav-table2 oxav-table3 oxav-table4 oxav-past-states stf-predictor sac-study byol-seed0 dreamer dreamer-study dreamer-steps dreamer-students dreamer-bricks byol-ablation report claims bench gpu-wheels clean clean-logs

help: ## list the targets
	@grep -E '^[a-zA-Z0-9_.-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  %-15s %s\n", $$1, $$2}'

setup: ## create .venv: torch (TORCH=...), drivelab and every plugins/* in editable mode, dev tools, launchers
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install $(TORCH)
	$(PY) -m pip install -e ".[$(EXTRAS)]" $(foreach p,$(PLUGINS),-e $(dir $(p)))
	$(PY) -m drivelab.plugins

test: ## the default test suite (fast; no `slow` tests)
	DRIVELAB_CPUS=$${DRIVELAB_CPUS:-1} $(PY) -m pytest $(PYTEST_ARGS)

test-slow: ## only the slow tests (pip-installs a throw-away plugin, full sweeps)
	$(PY) -m pytest $(PYTEST_ARGS) -m slow

test-all: ## every test
	$(PY) -m pytest $(PYTEST_ARGS) -m "slow or not slow"

lint: ## ruff (lint rules, formatting: make format fixes both) and the layer contracts (lint-imports)
	$(VENV)/bin/ruff check src plugins tests bench docs
	$(VENV)/bin/ruff format --check src plugins tests bench docs
	$(VENV)/bin/lint-imports

format: ## ruff format + fixes
	$(VENV)/bin/ruff check --fix src plugins tests bench docs
	$(VENV)/bin/ruff format src plugins tests bench docs

train: ## the main job: collect expert data if absent, train TEX-Drive, evaluate closed-loop (SCALE=, EXPERIMENT=, ARGS=)
	$(PY) -m drivelab.pipeline scale=$(SCALE) $(if $(EXPERIMENT),experiment=$(EXPERIMENT),) $(ARGS)

train-only: ## training alone on the data that exists (python -m drivelab.train)
	$(PY) -m drivelab.train scale=$(SCALE) $(if $(EXPERIMENT),experiment=$(EXPERIMENT),) $(ARGS)

dagger: ## DAgger rounds with the privileged expert: offline round 0, then student rollouts (β), expert labels, retrain (python -m drivelab.dagger; SCALE=, EXPERIMENT=, ARGS=)
	$(PY) -m drivelab.dagger scale=$(SCALE) $(if $(EXPERIMENT),experiment=$(EXPERIMENT),) $(ARGS)

dagger-study: ## DAgger against offline imitation: TEX-Drive and the default model x default/randomised traffic x 3 seeds, rounds 0..2, then the report (SCALE=small)
	$(PY) -m drivelab.collect scale=$(SCALE)
	$(PY) -m drivelab.collect scale=$(SCALE) +collect.randomize=declared data.root=data/expert-$(SCALE)-randomized
	$(call references,dagger_study)
	$(PY) -m drivelab.dagger --config-dir sweeps --config-name dagger_study scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/dagger_study.yaml --scale $(SCALE); exit $$status

rl: ## reinforcement learning in the suite, then the evaluator (python -m drivelab.rl; ENV=straight, ARGS=)
	$(PY) -m drivelab.rl scale=$(SCALE) $(if $(ENV),env=$(ENV),) $(ARGS)

collect: ## expert demonstrations into data/expert-$(SCALE) (resumes; ARGS="workers=N ...")
	$(PY) -m drivelab.collect scale=$(SCALE) $(ARGS)

evaluate: ## closed-loop suite: make evaluate CKPT=path/to.ckpt (or AGENT=expert|oracle|constant_velocity)
	$(PY) -m drivelab.evaluate agent=$(if $(CKPT),checkpoint,$(AGENT)) $(if $(CKPT),ckpt=$(CKPT),) scale=$(SCALE) $(ARGS)

robustness: ## the default suite against shifted traffic (conf/robustness/*.yaml), paired gaps + the expert row: make robustness CKPT=path (AGENT=expert|...; resume: ARGS=hydra.run.dir=DIR)
	$(PY) -m drivelab.robustness agent=$(if $(CKPT),checkpoint,$(AGENT)) $(if $(CKPT),ckpt=$(CKPT),) scale=$(SCALE) $(ARGS)

openloop: ## open-loop L2/ADE/FDE/collision/trust-region score/FPS on the val split: make openloop CKPT=path (or AGENT=constant_velocity)
	$(PY) -m drivelab.openloop agent=$(if $(CKPT),checkpoint,$(AGENT)) $(if $(CKPT),ckpt=$(CKPT),) scale=$(SCALE) $(ARGS)

raters: ## rater reference trajectories for openloop's trust-region score into data/expert-$(SCALE)/raters (cached; ARGS="workers=N force=true ...")
	$(PY) -m drivelab.raters scale=$(SCALE) $(ARGS)

plugins: ## table of installed plugins (group, name, distribution, version, doc)
	$(PY) -m drivelab.plugins

sweep: ## a multirun from sweeps/ in parallel jobs (SWEEP=example SCALE=... ARGS="hydra/launcher=slurm ...")
	$(PY) -m drivelab.train --config-dir sweeps --config-name $(SWEEP) scale=$(SCALE) $(ARGS)

# a study's reference rows (<sweep dir>/references/<agent>/eval.json, what its report reads):
# drivelab.evaluate without GIFs takes a reference row from the one cache of them,
# data/references/ (per evaluation setting, shared with the pipeline), and drives it only once
STUDY_REFS = outputs/sweeps/$(1)-$(SCALE)/references
define references
	$(PY) -m drivelab.evaluate agent=constant_velocity experiment=tex_base scale=$(SCALE) eval.gifs_per_scenario=0 hydra.run.dir=$(call STUDY_REFS,$(1))/constant_velocity
	$(PY) -m drivelab.evaluate agent=expert experiment=tex_base scale=$(SCALE) eval.gifs_per_scenario=0 hydra.run.dir=$(call STUDY_REFS,$(1))/expert
endef

ablation: ## TEX-Drive Table 4 (+ Tables 2, 3, Fig. 4): 7 rows x 3 seeds, then the report (SCALE=small)
	$(PY) -m drivelab.collect scale=$(SCALE)
	$(call references,tex_table4)
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name tex_table4 scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/tex_table4.yaml --scale $(SCALE); exit $$status

byol-seed0: ## BYOL-Drive's seed-0 failure: Base and +BeV x training seed x data seed (8 jobs), report -> results/byol_seed0 (SCALE=small)
	$(PY) -m drivelab.collect scale=$(SCALE) experiment=byol_drive
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name byol_seed0 scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/byol_seed0.yaml --scale $(SCALE); exit $$status

BYOL_RUNS = outputs/sweeps/byol_table4-$(SCALE)
# the study's per-scale windows budget: sweeps/budget/byol_table4/ (ARGS=windows_budget=... wins)
byol-ablation: ## BYOL-Drive Table 4 on the front camera: 4 rows x 3 seeds, linear probes, Fig. 6, report (SCALE=small)
	$(PY) -m drivelab.collect scale=$(SCALE) experiment=byol_drive
	$(call references,byol_table4)
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name byol_table4 scale=$(SCALE) $(ARGS); \
	  status=$$?; \
	  $(PY) -m drivelab_byol.probe --runs $(BYOL_RUNS) --max-chunks 300; \
	  $(PY) -m drivelab_byol.figures --ckpt $(BYOL_RUNS)/byol_table4/full/seed_0/checkpoints/last.ckpt --out results/byol_table4/fig6.png; \
	  $(PY) -m drivelab.report sweeps/byol_table4.yaml --scale $(SCALE); exit $$status

# Fig. 3's per-scale windows budget: sweeps/budget/tex_k2k3/ (ARGS=windows_budget=... wins)
sweep-k2k3: ## TEX-Drive Fig. 3: K2 swept (K3=2) and K3 swept (K2=3), 3 seeds, CSVs + curves.png
	$(PY) -m drivelab.collect scale=$(SCALE)
	$(call references,tex_k2k3)
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name tex_k2k3 scale=$(SCALE) $(ARGS); \
	  a=$$?; $(PY) -m drivelab.pipeline --config-dir sweeps --config-name tex_k3 scale=$(SCALE) $(ARGS); \
	  b=$$?; $(PY) -m drivelab.report sweeps/tex_k2k3.yaml --scale $(SCALE); exit $$((a || b))

routing: ## TEX-Drive Table 3 variants (E-MoE routing temperature, balance, momentum) into the Table 4 runs, then the report
	$(PY) -m drivelab.collect scale=$(SCALE)
	$(call references,tex_table4)
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name tex_table3 scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/tex_table4.yaml --scale $(SCALE); exit $$status

sweep-batching: ## window vs chunk batches and batch size x learning rate (TEX-Drive, 6 rows x 3 seeds), then the report
	$(PY) -m drivelab.collect scale=$(SCALE)
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name tex_batching scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/tex_batching.yaml --scale $(SCALE); exit $$status

NOISE_LEVELS ?= 0.06 0.02 0.015
sweep-noise: ## collection noise levels (one dataset each) against windows, frames per window and DS, then the report
	for p in $(NOISE_LEVELS); do $(PY) -m drivelab.collect scale=$(SCALE) collect.noise.start_prob=$$p \
	  'data.root=$${paths.data_dir}/expert-$${scale_name}-noise'$$p || exit $$?; done
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name tex_noise scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/tex_noise.yaml --scale $(SCALE); exit $$status

# Open X-AV (plugin drivelab-oxav; docs/results-oxav.md). Table 2 trains on the expert data;
# Tables 3-4 on the four sources of conf/data/mixture.yaml (collected once, each its own dataset).
OXAV_TARGET = '$${paths.data_dir}/oxav-target-$${scale_name}'
oxav-vocab: ## DiffusionLTF's trajectory vocabulary from the training split (EXPERIMENT=oxav/diffusion_ltf or oxav/mixture)
	$(PY) -m drivelab_oxav.vocab experiment=$(or $(EXPERIMENT),oxav/diffusion_ltf) scale=$(SCALE) $(ARGS)

# an Open X-AV study on the expert data: collect, raters, vocabulary, references, sweep, report
define oxav_planners
	$(PY) -m drivelab.collect scale=$(SCALE)
	$(PY) -m drivelab.raters scale=$(SCALE)
	$(PY) -m drivelab_oxav.vocab experiment=oxav/diffusion_ltf scale=$(SCALE)
	$(call references,$(1))
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name $(1) scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/$(1).yaml --scale $(SCALE); exit $$status
endef

oxav-table2: ## Open X-AV Table 2: LTF, DiffusionLTF, ensembling N=1,2,5,10 (one checkpoint); FDE, trust-region score, DS, SR; 3 seeds
	$(call oxav_planners,oxav_table2)

define oxav_mixture
	$(PY) -m drivelab.collect data=mixture scale=$(SCALE)
	$(PY) -m drivelab.raters scale=$(SCALE) data.root=$(OXAV_TARGET)
	$(PY) -m drivelab_oxav.vocab experiment=oxav/mixture scale=$(SCALE)
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name $(1) scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/$(1).yaml --scale $(SCALE); exit $$status
endef

oxav-table3: ## Open X-AV Table 3: every subset of the auxiliary sources in pre-training, post-training on the target; 3 post seeds
	$(call oxav_mixture,oxav_table3)

oxav-table4: ## Open X-AV Table 4: which auxiliary sources continue in post-training (pre-trained on all); 3 post seeds
	$(call oxav_mixture,oxav_table4)

oxav-past-states: ## Open X-AV Table 5 row 5: DiffusionLTF with and without past states as status tokens; FDE, trust-region score, DS, SR; 3 seeds
	$(call oxav_planners,oxav_past_states)

# STF-SAC's prediction tables (plugin drivelab-stf; docs/results-stf.md): 4 predictors x 3
# seeds on the expert data's neighbour tracks, one job per core (~20 min at small on 2 cores)
stf-predictor: ## STF-SAC trajectory prediction: STF, BiLSTM, Transformer, EGCN x 5 seeds; ADE/FDE, params, FLOPs, ms -> results/stf_predictor
	$(PY) -m drivelab.collect scale=$(SCALE)
	$(PY) -m drivelab_stf.predictor_train --config-dir sweeps --config-name stf_predictor scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab_stf.predictor_timing --runs outputs/sweeps/stf_predictor-$(SCALE); \
	  $(PY) -m drivelab.report sweeps/stf_predictor.yaml --scale $(SCALE); exit $$status

sac-study: ## STF-SAC decision tables: SAC with STF / EGCN / BiLSTM / no predictions x highway, intersection, obstacle setups x 3 seeds -> results/stf_sac
	$(MAKE) stf-predictor SCALE=$(SCALE)
	$(PY) -m drivelab.rl --config-dir sweeps --config-name stf_sac scale=$(SCALE) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/stf_sac.yaml --scale $(SCALE); exit $$status

dreamer: ## Think2Drive: the Dreamer planner on the straight roads (30 min at small), then the evaluator (ARGS=)
	$(PY) -m drivelab.rl experiment=think2drive/dreamer scale=$(SCALE) $(ARGS)

T2D_REFS = outputs/sweeps/think2drive-$(SCALE)/references
T2D_EVAL = eval.scenarios=[main_road_merge,overtake,hard_brake,cut_in,speed_limit] eval.episodes_per_scenario=$(if $(filter smoke,$(SCALE)),1,$(if $(filter paper,$(SCALE)),100,20)) eval.gifs_per_scenario=0
dreamer-study: ## Think2Drive Table 1: Dreamer vs model-free SAC, same wall-clock budget, 3 seeds -> results/think2drive (+ Fig. 2)
	$(PY) -m drivelab.evaluate agent=constant_velocity experiment=tex_base scale=$(SCALE) $(T2D_EVAL) hydra.run.dir=$(T2D_REFS)/constant_velocity
	$(PY) -m drivelab.evaluate agent=expert experiment=tex_base scale=$(SCALE) $(T2D_EVAL) hydra.run.dir=$(T2D_REFS)/expert
	$(PY) -m drivelab.rl --config-dir sweeps --config-name think2drive scale=$(SCALE) hydra.launcher.n_jobs=1 $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/think2drive.yaml --scale $(SCALE); \
	  $(PY) -m drivelab_dreamer.figures imagine --ckpt outputs/sweeps/think2drive-$(SCALE)/think2drive/dreamer/seed_0/checkpoints/last.ckpt --out results/think2drive/fig2.png; exit $$status

# the equal-experience study's references (the same evaluation as Tab. 1's) in its own runs dir
T2D_STEPS_REFS = outputs/sweeps/think2drive_steps-$(SCALE)/references
dreamer-steps: ## Think2Drive at equal env steps: Dreamer vs SAC x 3 budgets (small: 5k/10k/20k) x 3 seeds, wall clock off (~3.5 h at small) -> results/think2drive/steps*
	$(PY) -m drivelab.evaluate agent=constant_velocity experiment=tex_base scale=$(SCALE) $(T2D_EVAL) hydra.run.dir=$(T2D_STEPS_REFS)/constant_velocity
	$(PY) -m drivelab.evaluate agent=expert experiment=tex_base scale=$(SCALE) $(T2D_EVAL) hydra.run.dir=$(T2D_STEPS_REFS)/expert
	$(PY) -m drivelab.rl --config-dir sweeps --config-name think2drive_steps scale=$(SCALE) hydra.launcher.n_jobs=1 $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/think2drive_steps.yaml --scale $(SCALE); \
	  $(PY) -m drivelab_dreamer.figures steps --table results/think2drive/steps.csv --out results/think2drive/steps.png; exit $$status

T2D_STRAIGHT = collect.scenarios=[main_road_merge,overtake,hard_brake,cut_in,speed_limit]
dreamer-students: ## Think2Drive+TCP: the default model on the rule expert's and on the Dreamer's data (CKPT=, default: dreamer-study seed 0) -> results/think2drive/students
	$(PY) -m drivelab.collect scale=$(SCALE) $(T2D_STRAIGHT) data.root=data/expert-$(SCALE)-t2d-rule
	$(PY) -m drivelab.collect scale=$(SCALE) $(T2D_STRAIGHT) expert=checkpoint ckpt=$(or $(CKPT),outputs/sweeps/think2drive-$(SCALE)/think2drive/dreamer/seed_0/checkpoints/last.ckpt) data.root=data/expert-$(SCALE)-t2d-dreamer
	$(PY) -m drivelab.pipeline --config-dir sweeps --config-name think2drive_students scale=$(SCALE) $(T2D_EVAL) $(ARGS); \
	  status=$$?; $(PY) -m drivelab.report sweeps/think2drive_students.yaml --scale $(SCALE); exit $$status

dreamer-bricks: ## Think2Drive Fig. 3: one Dreamer run per brick removed -> results/think2drive/bricks.{png,csv}
	$(PY) -m drivelab.rl --config-dir sweeps --config-name think2drive_bricks scale=$(SCALE) hydra.launcher.n_jobs=1 $(ARGS); \
	  status=$$?; $(PY) -m drivelab_dreamer.figures bricks --runs outputs/sweeps/think2drive_bricks-$(SCALE) --out results/think2drive/bricks.png; exit $$status

report: ## re-run a study's report step only (STUDY=tex_table4|tex_k2k3|tex_batching|tex_noise|oxav_table2|oxav_table3|oxav_table4|oxav_past_states|byol_table4|stf_predictor|stf_sac|think2drive|think2drive_steps|think2drive_students|byol_seed0 SCALE=...; ARGS='--runs NEW --with-records docs/results' adds new seeds to the committed tables)
	$(PY) -m drivelab.report sweeps/$(STUDY).yaml --scale $(SCALE) $(ARGS)

claims: ## the claims ledger: every paper's claimed orderings against the committed tables -> docs/claims.md, docs/claims.csv
	$(PY) -m drivelab.claims

gpu-wheels: ## wheels for bench/gpu_check.sh (a GPU image with torch + Lightning, no network): drivelab's requirements less theirs and GPU_HAS's (e.g. GPU_HAS='pandas matplotlib'), for this Python (3.11)
	$(PY) bench/gpu_deps.py --closure $(GPU_HAS) > .gpu-wheels.txt
	$(PY) -m pip wheel -q --no-deps -w .gpu-wheels -r .gpu-wheels.txt
	du -sh .gpu-wheels

bench: ## benchmarks in bench/ (numbers: docs/performance.md): model + data medians and agent cost per planner family, Lightning vs plain PyTorch step, collection/eval throughput, TEX-Drive speed, DiffusionLTF, camera render time, BYOL-Drive step and closed-loop cost, Dreamer beside sheeprl (eager and compiled), huge pages on and off
	$(PY) -m bench
	$(PY) -m bench.lightning_overhead
	$(PY) -m bench.closed_loop
	$(PY) -m bench.tex
	$(PY) -m bench.oxav
	$(PY) -m bench.camera
	$(PY) -m bench.byol
	$(PY) -m bench.dreamer --sheeprl-compiled --out bench/dreamer.json
	$(PY) -m bench.hugepages

clean-logs: ## remove outputs/ (Hydra run and sweep folders, checkpoints, wandb)
	rm -rf outputs multirun

clean: clean-logs ## also remove the venv and build files
	rm -rf $(VENV) build dist src/*.egg-info plugins/*/src/*.egg-info .pytest_cache .ruff_cache

# nemo_lab: one target a job. `make install` then `make test`.
PYTHON ?= python
TORCH ?= torch==2.13.0
ARGS ?=

SEEDS ?= 0,1,2,3,4
# KITTI: every row on each sequence fold (test on the fold, validate on the next, train on the
# rest); one seed a fold: `make table-kitti` took 41.4 min on 2 cores at 3bb4c7d, alone on the
# machine (55.6 at 6bfa8f3; KITTI_FOLDS=0,1 halves it). `make tables` (5 seeds): 63.0 min at cdd54cc.
KITTI_FOLDS ?= 0,1,2,3
KITTI_SEEDS ?= 0
# The rows of the tables (one list: src/nemo_lab/report/paper.py), in the order a sweep launches
# them: learned rows fullest first, baselines last (packing; the report keeps the paper's order).
TABLE1 = $(shell $(PYTHON) -m nemo_lab.report.paper 1)
TABLE2 = $(shell $(PYTHON) -m nemo_lab.report.paper 2)
TABLES12 = $(shell $(PYTHON) -m nemo_lab.report.paper 1 2)
# Two jobs at a time, one torch thread each (the run default): small GRUs use two cores best so.
# Eager: compiled decoders make a step faster but a whole Table I job slower (84 s eager, 113 s
# compiled, README Performance); the committed tables ran eager (ARGS=compile=true compiles).
# Rows that share an ego stage train it once (run/stage_cache.py).
SWEEP ?= hydra/launcher=joblib hydra.launcher.n_jobs=2 trainer.enable_progress_bar=false

.PHONY: install test test-all train lint clean table1 table2 tables table-kitti table-ood bench

install:  ## torch first (the CPU build on disk by default; override TORCH=... for GPU), then the package
	$(PYTHON) -m pip install "$(TORCH)"
	$(PYTHON) -m pip install -e ".[dev]"

# One thread per process for the test suite: as fast on an idle machine, far faster on a busy one.
THREADS_ENV = OMP_NUM_THREADS=1 MKL_NUM_THREADS=1

# Two test processes (pytest-xdist), a test file to each at a time (module fixtures stay shared).
PARALLEL = -n 2 --dist loadfile

test:  ## fast suite (well under 10 minutes on 2 cores)
	$(THREADS_ENV) $(PYTHON) -m pytest -q $(PARALLEL)

test-all:  ## fast suite plus slow end-to-end checks
	$(THREADS_ENV) $(PYTHON) -m pytest -q $(PARALLEL) -m "slow or not slow"

train:  ## full NEMO (RNN-AE) on the default synthetic world; pass overrides with ARGS="..."
	$(PYTHON) -m nemo_lab experiment=rnn_ae $(ARGS)

table1:  ## every row of Table I x seeds on the synthetic world, then the report
	$(call sweep,table1,experiments/table1,$(TABLE1),table=1,,$(SEEDS))

table2:  ## every row of Table II x seeds on the synthetic world, then the report
	$(call sweep,table2,experiments/table2,$(TABLE2),table=2,,$(SEEDS))

# One stage folder for both sweeps: Table II's rows load the ego stages Table I's rows trained
# (a stage's key hashes every input it reads and the package's source: the same numbers).
TABLES_STAGES = $(CURDIR)/multirun/stages-tables
tables:  ## Tables I and II, Table II loading Table I's ego stages
	rm -rf $(TABLES_STAGES)
	$(MAKE) table1 table2 STAGES=$(TABLES_STAGES) VIA=tables

table-kitti:  ## Tables I and II rows on KITTI tracking x sequence folds, then the report
	$(call sweep,kitti,experiments/kitti,$(TABLES12),,data=kitti profile=kitti \
		data.folds.index=$(KITTI_FOLDS),$(KITTI_SEEDS))

# Out of distribution: every left-turn video is the test split, none trains or validates
# (data.split.held_out), so epistemic uncertainty has something to detect: RNN-A against
# RNN-AE, beside Const-Vel and ridge.
OOD_ROWS = rnn_ae,rnn_a,const_vel,ridge
OOD_SEEDS ?= 0
table-ood:  ## RNN-A and RNN-AE tested on a manoeuvre never trained on (left turns), then the report
	$(call sweep,ood,experiments/ood,$(OOD_ROWS),table=2,data.split.held_out=left,$(OOD_SEEDS))

# $(1) sweep name, $(2) report folder, $(3) experiments, $(4) report options, $(5) overrides,
# $(6) seeds.
# The report runs even when a job failed; the target still fails then.
define sweep
	@start=$$(date +%s); rc=0; rm -rf $(CURDIR)/multirun/$(1); \
	$(PYTHON) -m nemo_lab -m experiment=$(3) seed=$(6) $(5) \
		hydra.sweep.dir=$(CURDIR)/multirun/$(1) $(if $(STAGES),paths.stage_dir=$(STAGES)) \
		$(SWEEP) $(ARGS) || rc=$$?; \
	$(PYTHON) -m nemo_lab report runs=$(CURDIR)/multirun/$(1) $(4) out=$(2) \
		wall_time_s=$$(( $$(date +%s) - start )) "command='$(strip make $(or $(VIA),$@) $(ARGS))'"; \
	exit $$rc
endef

bench:  ## speed figures beside their baselines (writes bench.json)
	$(PYTHON) -m nemo_lab bench json=bench.json

lint:
	$(PYTHON) -m ruff check src tests
	$(PYTHON) -m ruff format --check src tests

clean:
	rm -rf outputs multirun .pytest_cache build src/*.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +

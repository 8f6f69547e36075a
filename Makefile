# The two commands a newcomer needs: `make demo` and `make test`. Each sets up .venv first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
WORKDIR ?= runs/demo

# Demo overrides, e.g. DEMO_TRAIN="--config.il.epochs=5 --config.il.average_epochs=1
# --config.apg.epochs=10 --config.apg.average_epochs=1" for a
# quick look (its policy is then far below the baselines).
DEMO_TRAIN ?=
DEMO_EVAL ?=

.PHONY: install constraints demo lint test test-fast bench gpu-check paper clean

# The exact versions of constraints.txt: those the tests and the shipped policy's numbers
# were made with. PYTHONWARNINGS: setuptools warns once per folder of the shipped
# policies' data (1,000 lines of "absent from the packages configuration"); it is package
# data, as pyproject.toml lists it.
$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	PYTHONWARNINGS=ignore $(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# Refresh constraints.txt from .venv (after `.venv/bin/pip install -U ...` of what you
# want newer, then `make test`): every installed version but umpjax's own.
constraints: $(STAMP)
	{ sed -n '/^#/p' constraints.txt; $(PY) -m pip freeze --exclude-editable | grep -v '^#'; } \
	  > constraints.txt.new
	mv constraints.txt.new constraints.txt

# The main job (26 min 50 s on 2 cores on a fresh clone, the install included):
# configs/il_rl.py:fast (`:shield` on a short clock: IL, then APG, through the safety
# shield), then Table I against the baselines (paired with CAPT), the shipped headline
# policy (pretrained/edge) on the same 50 worlds, and the run's APG policy paired with it.
# No GIFs, for time (evaluate.py draws them by default).
demo: $(STAMP)
	$(PY) train.py --config=configs/il_rl.py:fast --workdir=$(WORKDIR) $(DEMO_TRAIN)
	$(PY) evaluate.py --config=configs/evaluate.py \
	  --config.policies=lsap,capt,gnn_il,gnn_apg,hop0,hop1 --config.checkpoint=$(WORKDIR) \
	  --config.reference=capt --config.gif=False --workdir=$(WORKDIR)/table1 $(DEMO_EVAL)
	@echo; echo "The shipped policy (pretrained/edge) on the same worlds:"
	$(PY) evaluate.py --config=configs/evaluate.py --config.policies=capt,gnn_apg \
	  --config.checkpoint=pretrained/edge --config.reference=capt --config.gif=False \
	  --workdir=$(WORKDIR)/table1-shipped $(DEMO_EVAL)
	@echo
	$(PY) -m umpjax.compare --a=$(WORKDIR)/table1/results.json:gnn_apg \
	  --b=$(WORKDIR)/table1-shipped/results.json:gnn_apg

# ruff's lint rules are in pyproject.toml ([tool.ruff.lint]); `make test` runs them first.
lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

# The suite on every core (pytest-xdist), each test file on one worker, so that a file's
# compiled fixtures are compiled once. It ends with the 25 slowest tests, for trimming.
PYTEST := $(PY) -m pytest -q -n auto --dist loadfile --durations=25

test: lint
	$(PYTEST)

# The suite without the end-to-end tests marked slow.
test-fast: lint
	$(PYTEST) -m "not slow"

# Simulator peers, solver, rollout, training and scaling benchmarks: tables on stdout, JSON under
# benchmarks/results/. The shipped config's training is timed again on one core, as the
# shipped policies were trained; its IL update and a cold auction are traced op by op.
# Time to a policy: :fast (make demo's) trained, exported and evaluated (Table I, paired
# with :wide's exported APG policy) from a cold compile cache on both cores, the headline;
# `--configs fast,wide --cores 1,2` adds :wide, the longer one, and one core.
# PEERS_PYTHON: an interpreter with the optional extra `peers` (jaxmarl, vmas, lapx), in a
# venv of its own: `python3 -m venv ../peers-venv && ../peers-venv/bin/pip install
# torch==2.13.0 -e '.[peers]'`; without them the peers' columns say so in one line.
PEERS_PYTHON ?= $(PY)
bench: $(STAMP)
	$(PY) benchmarks/bench_peers.py --python $(PEERS_PYTHON) --out benchmarks/results/peers.json
	$(PEERS_PYTHON) benchmarks/bench_assignment.py --out benchmarks/results/assignment.json
	$(PY) benchmarks/bench_rollout.py --out benchmarks/results/rollout.json
	$(PY) benchmarks/bench_training.py --out benchmarks/results/training.json
	$(PY) benchmarks/bench_training.py --configs edge --cores 1 \
	  --out benchmarks/results/training_one_core.json
	$(PY) benchmarks/profile_ops.py --program il
	$(PY) benchmarks/profile_ops.py --program il --cores 1 \
	  --out benchmarks/results/profile_il_one_core.json
	$(PY) benchmarks/profile_ops.py --program auction
	$(PY) benchmarks/bench_scaling.py --out benchmarks/results/scaling.json
	$(PY) benchmarks/bench_time_to_policy.py --configs fast --cores 2 \
	  --reference exports/wide-seed0 --out benchmarks/results/time_to_policy.json

# On an accelerator machine: devices, solver, rollout and training timings (<= 8 min), as
# JSON in benchmarks/results/gpu_check.json; `--quick` (toy sizes) is its CPU test.
gpu-check: $(STAMP)
	$(PY) benchmarks/gpu_check.py --out benchmarks/results/gpu_check.json

# Every table and figure of the paper from the checkpoints of WORKDIR, and a report, in
# runs/paper/<name of WORKDIR> (a shipped WORKDIR such as pretrained/cpu stays unmodified);
# NUM_SIMS simulations per cell (the paper's 50; fewer for a quick look); IMPORT: modules
# of one's own baselines, layouts, metrics or stages (--import, docs/api.md), space-separated.
NUM_SIMS ?= 50
IMPORT ?=
paper: $(STAMP)
	$(PY) -m umpjax.report --workdir=$(WORKDIR) --num_sims=$(NUM_SIMS) \
	  --out=runs/paper/$(notdir $(abspath $(WORKDIR))) $(addprefix --import=,$(IMPORT))

clean:
	rm -rf $(VENV) runs .pytest_cache

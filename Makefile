# The two commands a newcomer needs: `make demo` and `make test`. Each sets up .venv first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
WORKDIR ?= runs/demo

# Demo training overrides (the tests shrink it: DEMO_TRAIN="--config.il.epochs=1 ...").
DEMO_TRAIN ?=
DEMO_EVAL ?=

.PHONY: install constraints demo lint test test-fast bench gpu-check paper clean

# The exact versions of constraints.txt: those the tests and the shipped policy's numbers
# were made with.
$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# Refresh constraints.txt from .venv (after `.venv/bin/pip install -U ...` of what you
# want newer, then `make test`): every installed version but umpjax's own.
constraints: $(STAMP)
	{ sed -n '/^#/p' constraints.txt; $(PY) -m pip freeze --exclude-editable | grep -v '^#'; } \
	  > constraints.txt.new
	mv constraints.txt.new constraints.txt

# The main job (about 26 min on 2 idle cores): the shipped policy's pipeline,
# configs/il_rl.py:cpu (IL, then APG), then Table I against the baselines, then the shipped
# policy (pretrained/cpu) on the same 50 worlds, to compare with.
demo: $(STAMP)
	$(PY) train.py --config=configs/il_rl.py:cpu --workdir=$(WORKDIR) $(DEMO_TRAIN)
	$(PY) evaluate.py --config=configs/evaluate.py \
	  --config.policies=lsap,capt,gnn_il,gnn_apg,hop0,hop1 --config.checkpoint=$(WORKDIR) \
	  --workdir=$(WORKDIR)/table1 $(DEMO_EVAL)
	@echo; echo "The shipped policy (pretrained/cpu) on the same worlds, to compare with:"
	$(PY) evaluate.py --config=configs/evaluate.py --config.policies=gnn_il,gnn_apg \
	  --config.checkpoint=pretrained/cpu --config.gif=False \
	  --workdir=$(WORKDIR)/table1-shipped $(DEMO_EVAL)

# ruff's lint rules are in pyproject.toml ([tool.ruff.lint]); `make test` runs them first.
lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

test: lint
	$(PY) -m pytest -q

# The suite without the end-to-end tests marked slow.
test-fast: lint
	$(PY) -m pytest -q -m "not slow"

# Simulator peers, solver, rollout, training and scaling benchmarks: tables on stdout, JSON under
# benchmarks/results/.
# PEERS_PYTHON: an interpreter with the optional extra `peers` (jaxmarl, vmas, lapx), in a
# venv of its own: `python3 -m venv ../peers-venv && ../peers-venv/bin/pip install
# torch==2.13.0 -e '.[peers]'`; without them the peers' columns say so in one line.
PEERS_PYTHON ?= $(PY)
bench: $(STAMP)
	$(PY) benchmarks/bench_peers.py --python $(PEERS_PYTHON) --out benchmarks/results/peers.json
	$(PEERS_PYTHON) benchmarks/bench_assignment.py --out benchmarks/results/assignment.json
	$(PY) benchmarks/bench_rollout.py --out benchmarks/results/rollout.json
	$(PY) benchmarks/bench_training.py --out benchmarks/results/training.json
	$(PY) benchmarks/bench_scaling.py --out benchmarks/results/scaling.json

# On an accelerator machine: devices, solver, rollout and training timings (<= 8 min), as
# JSON in benchmarks/results/gpu_check.json; `--quick` (toy sizes) is its CPU test.
gpu-check: $(STAMP)
	$(PY) benchmarks/gpu_check.py --out benchmarks/results/gpu_check.json

# Every table and figure of the paper from the checkpoints of WORKDIR, and a report, in
# runs/paper/<name of WORKDIR> (a shipped WORKDIR such as pretrained/cpu stays unmodified);
# NUM_SIMS simulations per cell (the paper's 50; fewer for a quick look).
NUM_SIMS ?= 50
paper: $(STAMP)
	$(PY) -m umpjax.report --workdir=$(WORKDIR) --num_sims=$(NUM_SIMS) \
	  --out=runs/paper/$(notdir $(abspath $(WORKDIR)))

clean:
	rm -rf $(VENV) runs .pytest_cache

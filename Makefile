# The two commands a newcomer needs: `make demo` and `make test`. Each sets up .venv first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
WORKDIR ?= runs/demo

.PHONY: install demo lint test test-fast bench gpu-check paper clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The main job: the quick IL -> RL pipeline on the CPU, then Table I against the baselines.
demo: $(STAMP)
	$(PY) train.py --config=configs/il_rl.py:quick --workdir=$(WORKDIR)
	$(PY) evaluate.py --config=configs/evaluate.py \
	  --config.policies=lsap,capt,gnn_il,gnn_rl,hop0,hop1 --config.checkpoint=$(WORKDIR) \
	  --workdir=$(WORKDIR)/table1

# ruff's lint rules are in pyproject.toml ([tool.ruff.lint]); `make test` runs them first.
lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

test: lint
	$(PY) -m pytest -q

# The suite without the end-to-end tests marked slow.
test-fast: lint
	$(PY) -m pytest -q -m "not slow"

# Solver, rollout, training and scaling benchmarks: tables on stdout, JSON under
# benchmarks/results/.
bench: $(STAMP)
	$(PY) benchmarks/bench_assignment.py --out benchmarks/results/assignment.json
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

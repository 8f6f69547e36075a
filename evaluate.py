"""Evaluates policies on cells (N, ρ) of the world: the paper's Tables I–II, Figs. 3–6.

  python evaluate.py --config=configs/evaluate.py --workdir=runs/table1
  python evaluate.py --config=configs/evaluate.py:grid --config.policies=gnn,lsap \
      --config.checkpoint=runs/train --workdir=runs/grid
  python evaluate.py --config=configs/evaluate.py --config.n_agents=20,50,100 \
      --config.density=0.5,1 --config.num_sims=10 --workdir=runs/small_grid

Writes DIR/results.json (docs/design.md §14), coverage.npz, table.md and figures (see
umpjax/evaluation/evaluation.py). `--help` lists the config's variants and every field. Installed,
the same command is `umpjax-evaluate` (umpjax/commands.py).
"""

from umpjax import commands

if __name__ == "__main__":
    commands.evaluate()

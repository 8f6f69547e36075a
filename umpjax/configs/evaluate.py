"""Evaluation of policies on cells (N, ρ) of the world (paper §IV, Tables I–II, Figs. 3–6).

`python evaluate.py --config=configs/evaluate.py --workdir=runs/table1` reproduces Table I
(N=100, ρ=1, 50 simulations); `--config=configs/evaluate.py:grid` the grid of Table II and
Figs. 4–6. Lists are comma-separated strings: `--config.n_agents=20,50,100
--config.density=0.5,1 --config.policies=lsap,hop1,gnn --config.checkpoint=runs/train`;
`--config.reference=capt` adds to every other policy's row the mean paired difference to
CAPT on the same worlds and its 95 % interval. The settings, their defaults and checks
are `umpjax.evaluation.params.EvalParams`.
"""

import ml_collections

from umpjax.evaluation import params

VARIANTS = params.VARIANTS


def get_config(variant: str | None = None) -> ml_collections.ConfigDict:
    return params.default_config(variant)

"""Evaluation of policies on cells (N, ρ) of the world (paper §IV, Tables I–II, Figs. 3–6).

`python evaluate.py --config=configs/evaluate.py --workdir=runs/table1` reproduces Table I
(N=100, ρ=1, 50 simulations); `--config=configs/evaluate.py:grid` the grid of Table II and
Figs. 4–6. Lists are comma-separated strings: `--config.n_agents=20,50,100
--config.density=0.5,1 --config.policies=lsap,hop1,gnn --config.checkpoint=runs/train`.
"""

import dataclasses

import ml_collections

from umpjax.world import WorldParams


def get_config(variant: str | None = None) -> ml_collections.ConfigDict:
    config = ml_collections.ConfigDict()
    # lsap, capt, hop0, hopD (D >= 1); gnn (latest stage of `checkpoint`), gnn_il, gnn_rl.
    config.policies = "lsap,capt,hop0,hop1"
    config.checkpoint = ""  # --workdir of a train.py run; needed by the gnn policies
    # Every combination of these is one cell, one row of results.json.
    config.n_agents = "100"
    config.density = "1.0"
    config.num_sims = 50  # paper: 50 simulations per cell
    config.seed = 0  # initial conditions depend on (seed, N, ρ) only: paired across policies
    config.chunk = 50  # at most this many simulations per compiled call (bounds memory)
    config.gif = True  # animate one rollout of each policy in the first cell

    # The world of docs/design.md §3 (`WorldParams`; N and ρ come from the lists above).
    config.update({name: value for name, value in dataclasses.asdict(WorldParams()).items()
                   if name not in ("n_agents", "density")})

    if variant == "grid":
        # Table II / Figs. 4–6: N = 20..500 robots at ρ = 0.2..5 robots per m².
        config.n_agents = "20,50,100,200,500"
        config.density = "0.2,0.5,1,2,5"
        config.gif = False
    elif variant not in (None, ""):
        raise ValueError(f"variant={variant!r}: configs/evaluate.py knows '' and 'grid'")
    return config

"""Draws docs/scenarios.png: one sample of each start layout (docs/design.md §3), N = 100,
ρ = 1, the key of simulation 0 of the Table I cell.

    python docs/scenarios_figure.py [--out docs/scenarios.png]
"""

import argparse

import jax

from umpjax.evaluation import cells
from umpjax.reporting import charts
from umpjax.sim import world

SCENARIOS = ("uniform", "gaussian_uniform", "circle", "two_lines", "clusters_5", "clusters_25")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/scenarios.png")
    args = parser.parse_args()
    key = cells.cell_keys(0, 100, 1.0, 1)[0]
    samples = {}
    for scenario in SCENARIOS:
        params = world.WorldParams(scenario=scenario)
        state = jax.jit(lambda k, p=params: world.reset(k, p))(key)
        samples[scenario] = (state.positions, state.goals, params.width)
    charts.plot_scenarios(samples, args.out, title="start layouts, N = 100, ρ = 1")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

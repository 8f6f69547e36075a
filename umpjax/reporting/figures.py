"""The figures of an evaluation from its rows and c(t) curves: Fig. 3 at the grid's centre,
Figs. 4–6 and the Δ map for grids, the scenario figures and the delay plot (the charts
themselves are `charts`'). Where a row carries the paper's numbers (its `paper_*`
fields), Fig. 3's legend, Fig. 6's cell and the delay plot show them, as the paper's."""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence

import jax
import numpy as np

from umpjax.policies import policy_names
from umpjax.reporting import charts, stats
from umpjax.reporting.grid import Grid, lookup
from umpjax.reporting.tables import grid_values
from umpjax.sim.world import WorldParams, reset


def write_figures(
    rows: Sequence[dict], curves: dict, grid: Grid, dt: float, workdir: str
) -> list[str]:
    """Fig. 3 for the N=100, ρ=1 cell (or the closest), Figs. 4–6 for grids.

    curves: row_key -> (mean, std, ci95) of c(t) over simulations, `(T+1,)` each and
    ci95 `(2, T+1)`.
    """
    n0, d0 = grid.center
    written = [coverage_figure(rows, curves, grid, dt, workdir)]
    if len(grid.scenarios) > 1:
        written += scenario_figures(curves, grid, dt, workdir)
    if len(grid.n_agents) > 1:
        written.append(_coverage_by(curves, grid, dt, workdir, "n_agents"))
    if len(grid.densities) > 1:
        written.append(_coverage_by(curves, grid, dt, workdir, "density"))
    if grid.is_grid:
        written.append(
            charts.plot_heatmap(
                {
                    name: grid_values(rows, grid, name, "discounted_coverage")
                    for name in grid.policies
                },
                grid.n_agents,
                grid.densities,
                os.path.join(workdir, "coverage_heatmap.png"),
                title="discounted coverage",
                paper={  # Table I's, in its cell (N = 100, ρ = 1)
                    name: grid_values(rows, grid, name, "paper_discounted_coverage", np.nan)
                    for name in grid.policies
                },
            )
        )
    if grid.is_grid and PAIRED_HEATMAP_REFERENCE in grid.policies:
        written.append(paired_heatmap(rows, grid, workdir))
    if len(grid.comm_intervals) > 1:
        written.append(
            charts.plot_delay(
                {
                    name: [
                        lookup(rows, grid.key(name, n0, d0, comm_interval=c))
                        for c in grid.comm_intervals
                    ]
                    for name in grid.policies  # evaluation runs Δ > 0 for these only
                },
                os.path.join(workdir, "delay.png"),
                title=f"communication delay, N={n0}, ρ={d0:g}",
            )
        )
    return written


def _coverage_by(curves: dict, grid: Grid, dt: float, workdir: str, axis: str) -> str:
    """Fig. 4 (`axis` 'n_agents': one c(t) per team size at the centre's ρ,
    `coverage_by_n.png`) or Fig. 5 ('density': one per density at the centre's N,
    `coverage_by_density.png`), a panel per policy."""
    n0, d0 = grid.center
    if axis == "n_agents":
        cells = {f"N={n}": (n, d0) for n in grid.n_agents}
        stem, title, legend = "coverage_by_n", f"coverage by team size, ρ={d0:g}", "team size"
    else:
        cells = {f"ρ={d:g}": (n0, d) for d in grid.densities}
        stem, title, legend = "coverage_by_density", f"coverage by density, N={n0}", "density"
    return charts.plot_coverage_by(
        {
            name: {label: curves[grid.key(name, n, d)] for label, (n, d) in cells.items()}
            for name in grid.policies
        },
        dt,
        os.path.join(workdir, f"{stem}.png"),
        title=title,
        legend_title=legend,
    )


def coverage_figure(rows: Sequence[dict], curves: dict, grid: Grid, dt: float, workdir: str) -> str:
    """Fig. 3, `coverage.png`: c(t) of every policy at the grid's centre cell, each legend
    entry with its discounted coverage (and the paper's, where it has one)."""
    n0, d0 = grid.center
    centre = {name: lookup(rows, grid.key(name, n0, d0)) for name in grid.policies}
    return charts.plot_coverage(
        {name: curves[grid.key(name, n0, d0)] for name in grid.policies},
        dt,
        os.path.join(workdir, "coverage.png"),
        labels={  # each policy's discounted coverage, and the paper's where it has one
            name: f"{charts.policy_label(name)}: {row['discounted_coverage']:.3f}"
            + (
                f" (paper {row['paper_discounted_coverage']:.2f})"
                if "paper_discounted_coverage" in row
                else ""
            )
            for name, row in centre.items()
        },
        title=f"coverage, N={n0}, ρ={d0:g}, {grid.scenarios[0]} layout "
        f"({rows[0]['num_sims']} simulations)",
    )


def scenario_figures(curves: dict, grid: Grid, dt: float, workdir: str) -> list[str]:
    """`coverage_by_scenario.png` (one panel per policy, one c(t) per start layout) and
    `layouts.png` (one sampled world of each layout) at the grid's centre cell."""
    n0, d0 = grid.center
    samples = {}
    for scenario in grid.scenarios:
        world = WorldParams(n_agents=n0, density=d0, scenario=scenario)
        state = reset(jax.random.PRNGKey(0), world)
        samples[scenario] = (np.asarray(state.positions), np.asarray(state.goals), world.width)
    return [
        charts.plot_coverage_by(
            {
                name: {s: curves[grid.key(name, n0, d0, scenario=s)] for s in grid.scenarios}
                for name in grid.policies
            },
            dt,
            os.path.join(workdir, "coverage_by_scenario.png"),
            title=f"coverage by start layout, N={n0}, ρ={d0:g}",
            legend_title="start layout",
        ),
        charts.plot_scenarios(
            samples,
            os.path.join(workdir, "layouts.png"),
            title=f"the start layouts, N={n0}, ρ={d0:g} (one sampled world each)",
        ),
    ]


# The grid's Δ map pairs every learned policy with this baseline (the README's claim).
PAIRED_HEATMAP_REFERENCE = "capt"


def paired_heatmap(rows: Sequence[dict], grid: Grid, workdir: str, seed: int = 0) -> str:
    """`delta_vs_capt.png`: each learned policy's discounted coverage minus CAPT's on the
    same worlds, per (N, ρ) cell, with its interval: the row's own paired fields when it
    was paired with CAPT, else `paired_fields` with bootstrap seed `seed`."""
    reference = PAIRED_HEATMAP_REFERENCE
    metric = "discounted_coverage"
    deltas = {}
    for name in grid.policies:
        if name == reference or policy_names.is_baseline(name):
            continue
        mean = np.full((len(grid.densities), len(grid.n_agents)), np.nan)
        interval = np.full((2, *mean.shape), np.nan)
        for (r, d), (c, n) in itertools.product(
            enumerate(grid.densities), enumerate(grid.n_agents)
        ):
            row, ref = lookup(rows, grid.key(name, n, d)), lookup(rows, grid.key(reference, n, d))
            if row.get("paired_reference") != reference:
                if "per_simulation" not in row or "per_simulation" not in ref:
                    continue
                row = {**row, **stats.paired_fields(row, ref, seed)}
            mean[r, c] = row[f"{metric}_paired_diff"]
            interval[:, r, c] = row[f"{metric}_paired_ci95"]
        deltas[name] = (mean, interval)
    return charts.plot_paired_heatmap(
        deltas,
        grid.n_agents,
        grid.densities,
        os.path.join(workdir, f"delta_vs_{reference}.png"),
        reference,
    )

"""What an evaluation writes and reads back, and the paper's numbers to set beside it.

The files of an evaluation workdir (docs/design.md §13–§15): `results.json` (the rows and
the config they were run with), `coverage.npz` (the c(t) curves), `table.md`, for grids
`table2.{md,csv}` (collisions per 100 robots) and `coverage_grid.{md,csv}`, the figures
(Figs. 3–6) and the animations. Nothing here runs a simulation: `umpjax.evaluation.evaluation` runs
the cells and calls these writers, and `redraw_figures(workdir)` draws the figures again
from the files alone.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import itertools
import json
import math
import os
import time
import zipfile
from collections.abc import Sequence

import jax
import numpy as np

from umpjax.policies import policy_names
from umpjax.reporting import plots, stats
from umpjax.sim import metrics
from umpjax.sim.world import WorldParams, reset
from umpjax.storage import workdirs

# Paper Table I (N=100, ρ=1, 50 simulations): discounted coverage, collisions, near.
PAPER_TABLE1 = {
    "LSAP": (0.84, 4.10, 42.80),
    "CAPT": (0.70, 0.00, 2.18),
    "GNN (IL)": (0.72, 45.20, 75.90),
    "GNN (RL)": (0.76, 0.02, 1.28),
    "0-Hop": (0.57, 10241.38, 10614.20),
    "1-Hop": (0.70, 40.90, 147.58),
}
# Paper Table II: GNN (RL) collisions per 100 robots, {ρ: values for N = 20..500}.
PAPER_TABLE2_NS = (20, 50, 100, 200, 500)
PAPER_TABLE2 = {
    0.2: (152.20, 119.56, 99.94, 72.45, 57.76),
    0.5: (16.40, 10.08, 9.24, 8.30, 8.28),
    1.0: (0.20, 0.28, 0.00, 0.20, 0.89),
    2.0: (0.40, 0.00, 0.50, 0.01, 0.04),
    5.0: (0.00, 0.04, 0.04, 0.04, 0.10),
}


def paper_values(label: str | None, params: WorldParams) -> dict:
    """The paper's numbers for the cell `params` of the policy it calls `label`.

    label: 'LSAP', 'GNN (RL)', ... (`policy_names.paper_label`), or None. The numbers are
    the `paper_*` fields of a results.json row, given only where the paper has the cell
    and the world is the default one (docs/design.md §3, §14).
    """
    if label is None or params.replace(n_agents=100, density=1.0) != WorldParams():
        return {}
    out = {}
    if params.n_agents == 100 and params.density == 1.0 and label in PAPER_TABLE1:
        out.update(
            zip(
                ("paper_discounted_coverage", "paper_collisions", "paper_near_collisions"),
                PAPER_TABLE1[label],
            )
        )
    if (
        label == "GNN (RL)"
        and params.density in PAPER_TABLE2
        and params.n_agents in PAPER_TABLE2_NS
    ):
        out["paper_collisions_per_100"] = PAPER_TABLE2[params.density][
            PAPER_TABLE2_NS.index(params.n_agents)
        ]
    if out:
        out["paper_reference"] = label
    return out


@dataclasses.dataclass(frozen=True)
class Grid:
    """The policies, team sizes N, densities ρ, scenarios and communication intervals that
    the tables and figures lay out. The (N, ρ) tables and figures are of the first
    scenario and interval; the scenario table and the delay plot are at the (N, ρ) of
    Fig. 3 (N = 100, ρ = 1 or the closest)."""

    policies: tuple[str, ...]
    n_agents: tuple[int, ...]
    densities: tuple[float, ...]
    scenarios: tuple[str, ...] = ("uniform",)
    comm_intervals: tuple[float, ...] = (0.0,)

    @property
    def is_grid(self) -> bool:
        return len(self.n_agents) > 1 or len(self.densities) > 1

    @property
    def cells(self) -> list[tuple[int, float, str, float]]:
        """(N, ρ, scenario, comm_interval) of every cell, in the order they run."""
        return [
            (n, d, s, c)
            for s in self.scenarios
            for c in self.comm_intervals
            for n in self.n_agents
            for d in self.densities
        ]

    def key(self, name: str, n: int, density: float, scenario=None, comm_interval=None):
        """The row_key of a cell; scenario and interval default to the first of the grid."""
        return (
            name,
            n,
            density,
            self.scenarios[0] if scenario is None else scenario,
            self.comm_intervals[0] if comm_interval is None else comm_interval,
        )

    @property
    def center(self) -> tuple[int, float]:
        """(N, ρ) of Fig. 3: N = 100, ρ = 1, or the closest the grid has."""
        return _closest(self.n_agents, 100), _closest(self.densities, 1.0)


# The grid's axes (those of `Grid.cells` and `row_key`, in their order): the world's fields
# of which every combination is one cell (its other fields are one value), each with its
# value in the rows written before it was an axis (None: an axis from the first version).
AXES = {"n_agents": None, "density": None, "scenario": "uniform", "comm_interval": 0.0}
# The axes added later, and that value.
AXIS_DEFAULTS = {axis: old for axis, old in AXES.items() if old is not None}


def row_value(row: dict, axis: str):
    """The row's value of a grid axis (`AXIS_DEFAULTS` for rows that predate it)."""
    return row.get(axis, AXIS_DEFAULTS.get(axis))


def row_key(row: dict) -> tuple:
    """(policy, N, ρ, scenario, comm_interval): the cell of a results.json row."""
    return (
        row["policy"],
        row["n_agents"],
        row["density"],
        row_value(row, "scenario"),
        row_value(row, "comm_interval"),
    )


# --------------------------------------------------------------------------- pairing


def per_simulation_metrics() -> tuple[str, ...]:
    """The per-simulation numbers a row keeps (`per_simulation`, docs/design.md §14): every
    registered metric (`metrics.METRICS`), and c(T)."""
    return (*metrics.METRICS, "final_coverage")


def paired_metrics() -> tuple[str, ...]:
    """Those with a paired difference against the reference policy (collisions per 100
    robots are the collisions scaled)."""
    return (*per_simulation_metrics(), "collisions_per_100")


def per_world(row: dict, metric: str) -> np.ndarray:
    """`metric` of each world of the row's cell, `(num_sims,)`: simulation i of every
    policy of a cell starts from the same world; a row of several seeds (seed-major, as
    pooled) is averaged over its seeds on each world."""
    name = "collisions" if metric == "collisions_per_100" else metric
    values = np.asarray(row["per_simulation"][name], np.float64).reshape(-1, row["num_sims"])
    values = values.mean(axis=0)
    return values / (row["n_agents"] / 100) if metric == "collisions_per_100" else values


def paired_fields(row: dict, reference: dict, seed: int) -> dict:
    """The paired fields of `row` against the `reference` row of the same cell: for every
    `paired_metrics()` m, `m_paired_diff` (row minus reference, mean over the worlds both
    ran: the first `paired_num_sims`) and `m_paired_ci95` (its bootstrap interval,
    `stats.paired_difference` with the evaluation's seed)."""
    count = min(row["num_sims"], reference["num_sims"])
    out: dict = {"paired_reference": reference["policy"], "paired_num_sims": count}
    for metric in paired_metrics():
        diff, ci95 = stats.paired_difference(
            per_world(row, metric)[:count], per_world(reference, metric)[:count], seed
        )
        out[f"{metric}_paired_diff"] = diff
        out[f"{metric}_paired_ci95"] = ci95
    return out


def _is_paired_field(name: str) -> bool:
    return name.startswith("paired_") or name.endswith(("_paired_diff", "_paired_ci95"))


def with_paired(rows: Sequence[dict], reference: str, seed: int, cell=None) -> list[dict]:
    """`rows` with the paired fields of every row whose cell has a row of the policy
    `reference` (both with per-simulation metrics; rows of older files have none), and
    no paired fields elsewhere ('' : none at all). cell: only the rows of this cell
    (row_key without the policy) are done again, the others kept as they are."""
    by_key = {row_key(r): r for r in rows}
    out = []
    for row in rows:
        if cell is None or row_key(row)[1:] == cell:
            row = {k: v for k, v in row.items() if not _is_paired_field(k)}
            ref = by_key.get((reference, *row_key(row)[1:]), {})
            if row["policy"] != reference and "per_simulation" in row and "per_simulation" in ref:
                row.update(paired_fields(row, ref, seed))
        out.append(row)
    return out


def _signed(value: float, digits: int) -> str:
    return f"{value:+.{digits}f}"


def format_paired(row: dict, metric: str, digits: int) -> str:
    """'+0.010 [+0.004, +0.016]': the mean paired difference to the reference and its 95 %
    interval; '—' for a row without one (the reference itself, or an older row)."""
    if f"{metric}_paired_diff" not in row:
        return "—"
    low, high = row[f"{metric}_paired_ci95"]
    return (
        f"{_signed(row[f'{metric}_paired_diff'], digits)} "
        f"[{_signed(low, digits)}, {_signed(high, digits)}]"
    )


# --------------------------------------------------------------------------- tables


def _pm(row: dict, metric: str, digits: int) -> str:
    """'mean ± std [low, high]': the 95 % interval of the mean (docs/design.md §14)."""
    mean, std, (low, high) = row[metric], row[metric + "_std"], row[metric + "_ci95"]
    return f"{mean:.{digits}f} ± {std:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _table_metrics() -> list[tuple[str, str, str, int, bool]]:
    """(column, metric, paper key, digits, paired column) of every registered metric."""
    return [
        (m.label, name, f"paper_{name}", m.digits, m.paired) for name, m in metrics.METRICS.items()
    ]


def _with_paper(row: dict, metric: str, paper: str, digits: int) -> str:
    cell = _pm(row, metric, digits)
    return cell + (f" (paper {row[paper]:.2f})" if paper in row else "")


def _number(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def format_table(rows: Sequence[dict]) -> str:
    """Markdown table of all rows, under a line saying what the cells are: mean ± std over
    simulations [95 % bootstrap interval of the mean] (paper: its number for the cell,
    where it has one), c(T) beside the discounted coverage, and, where some row has them,
    the paired differences to the reference policy ('Δ vs <reference>', docs/design.md
    §14). N, ρ and the simulations are columns where the rows differ in them, else in the
    line above; collisions per 100 robots are the grid tables' (`write_grid_tables`)."""
    columns = {"N": "n_agents", "ρ": "density", "sims": "num_sims"}
    shared = {c: f for c, f in columns.items() if len({r[f] for r in rows}) == 1}
    axes = [a for a in AXIS_DEFAULTS if any(row_value(r, a) != AXIS_DEFAULTS[a] for r in rows)]
    references = sorted({r["paired_reference"] for r in rows if "paired_reference" in r})
    against = f"Δ vs {', '.join(references)}"
    head = ["policy", "paper's name", *[c for c in columns if c not in shared]]
    head += [{"comm_interval": "Δ (s)"}.get(a, a) for a in axes]
    for column, metric, _, _, paired in _table_metrics():
        head.append(column)
        if metric == "discounted_coverage":
            head.append("c(T)")
        if metric == "collisions":
            head.append("per 100 robots")
        if paired and references:
            head.append(f"{against} ({column.split(' (')[0]})")
    head += ["solver", "s (run + compile)"]
    first = rows[0] if rows else {}
    cell = ", ".join(
        f"{c} = {_number(first[f])}" if c != "sims" else f"{first[f]} simulations"
        for c, f in shared.items()
    )
    lines = [
        (f"{cell}. " if cell else "")
        + "Mean ± std over simulations [95 % bootstrap interval of the mean]; c(T): the "
        "coverage at the last step; collisions: robot pairs closer than 2R, counted at "
        "every step (pair-steps), per simulation and per 100 robots"
        + (
            f"; {against}: the mean paired difference on the same worlds [its 95 % interval]"
            if references
            else ""
        )
        + "; solver: simulations whose every assignment converged.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in rows:
        cells = [row["policy"], plots.policy_label(row["policy"])]
        cells += [_number(row[f]) for c, f in columns.items() if c not in shared]
        cells += [f"{row_value(row, a):g}" if a == "comm_interval" else row[a] for a in axes]
        for _, metric, paper, digits, paired in _table_metrics():
            cells.append(_with_paper(row, metric, paper, digits))
            if metric == "discounted_coverage":
                cells.append(f"{row['final_coverage']:.3f}")
            if metric == "collisions":
                cells.append(f"{row[metric] / (row['n_agents'] / 100):.2f}")
            if paired and references:
                cells.append(format_paired(row, metric, digits))
        cells += [
            f"{row['solver_converged']:.0%}",
            f"{row['seconds'] + row['compile_seconds']:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def distinct_delay_rows(rows: Sequence[dict]) -> tuple[list[dict], list[str]]:
    """`rows` with each policy whose rows are the same at every communication interval (one
    that exchanges no messages, hop0) kept once, at its first interval; returns (rows, the
    policies kept once)."""
    numbers = per_simulation_metrics()
    by_policy: dict = {}
    for row in rows:
        by_policy.setdefault(row["policy"], []).append(row)
    once = [
        name
        for name, group in by_policy.items()
        if len(group) > 1 and len({tuple(r[m] for m in numbers) for r in group}) == 1
    ]
    kept = [r for r in rows if r["policy"] not in once or r is by_policy[r["policy"]][0]]
    return kept, once


def format_paper_table2(results: dict, name: str) -> str | None:
    """Markdown table of `name`'s collisions per 100 robots beside the paper's GNN (RL)
    Table II, in the cells of the paper's grid that `results` holds; None when the world
    is not the paper's (docs/design.md §3) or no cell is the paper's."""
    fields = {f.name for f in dataclasses.fields(WorldParams)} - set(AXES)
    world = results["config"]["world"]
    if any(world.get(f, getattr(WorldParams(), f)) != getattr(WorldParams(), f) for f in fields):
        return None
    rows = {(r["n_agents"], r["density"]): r for r in results["rows"] if r["policy"] == name}
    rows = {k: r for k, r in rows.items() if row_value(r, "scenario") == "uniform"}
    ns = [n for n in PAPER_TABLE2_NS if any(k[0] == n for k in rows)]
    densities = [d for d in PAPER_TABLE2 if any(k[1] == d for k in rows)]
    if not ns or not densities:
        return None
    lines = [
        f"Collisions per 100 robots of {name} / the paper's GNN (RL); rows ρ, columns N.",
        "",
        "| ρ \\ N | " + " | ".join(map(str, ns)) + " |",
        "|" + "---|" * (len(ns) + 1),
    ]
    for d in densities:
        cells = [
            f"{rows[n, d]['collisions_per_100']:.2f} / "
            f"{PAPER_TABLE2[d][PAPER_TABLE2_NS.index(n)]:.2f}"
            if (n, d) in rows
            else "—"
            for n in ns
        ]
        lines.append(f"| {d:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _lookup(rows, key):
    for row in rows:
        if row_key(row) == key:
            return row
    raise KeyError(key)


def grid_values(rows: Sequence[dict], grid: Grid, name: str, metric: str) -> np.ndarray:
    """`metric` of policy `name` over the grid: `(len(densities), len(n_agents))`, rows ρ,
    columns N."""
    return np.array(
        [
            [_lookup(rows, grid.key(name, n, d))[metric] for n in grid.n_agents]
            for d in grid.densities
        ]
    )


def write_grid_tables(
    rows: Sequence[dict], grid: Grid, workdir: str, stem: str, metric: str, title: str, digits: int
) -> None:
    """`stem`.md (one table per policy, rows ρ, columns N, mean ± std [95 % interval]) and
    `stem`.csv (the means)."""
    paired = any(f"{metric}_paired_diff" in row for row in rows)
    md = [
        f"## {title}",
        "",
        "Mean ± std over simulations [95 % bootstrap interval of the mean]; "
        + (
            "Δ: the mean paired difference to the reference policy on the same worlds "
            "[its 95 % interval]; "
            if paired
            else ""
        )
        + "rows ρ (robots/m²), columns N.",
    ]
    with open(os.path.join(workdir, f"{stem}.csv"), "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["policy", "density"] + [f"N={n}" for n in grid.n_agents])
        for name in grid.policies:
            md += [
                "",
                f"### {name}",
                "",
                "| ρ \\ N | " + " | ".join(map(str, grid.n_agents)) + " |",
                "|" + "---|" * (len(grid.n_agents) + 1),
            ]
            for d in grid.densities:
                cells, values = [], []
                for n in grid.n_agents:
                    row = _lookup(rows, grid.key(name, n, d))
                    cell = _with_paper(row, metric, f"paper_{metric}", digits)
                    if f"{metric}_paired_diff" in row:
                        cell += (
                            f"; Δ vs {row['paired_reference']} {format_paired(row, metric, digits)}"
                        )
                    cells.append(cell)
                    values.append(f"{row[metric]:.{digits + 2}f}")
                md.append(f"| {d:g} | " + " | ".join(cells) + " |")
                out.writerow([name, f"{d:g}"] + values)
    with open(os.path.join(workdir, f"{stem}.md"), "w") as f:
        f.write("\n".join(md) + "\n")


# --------------------------------------------------------------------------- figures


def _closest(values: Sequence[float], target: float) -> float:
    return min(values, key=lambda v: abs(math.log(v / target)))


def write_figures(
    rows: Sequence[dict], curves: dict, grid: Grid, dt: float, workdir: str
) -> list[str]:
    """Fig. 3 for the N=100, ρ=1 cell (or the closest), Figs. 4–6 for grids.

    curves: row_key -> (mean, std, ci95) of c(t) over simulations, `(T+1,)` each and
    ci95 `(2, T+1)`.
    """
    n0, d0 = grid.center
    centre = {name: _lookup(rows, grid.key(name, n0, d0)) for name in grid.policies}
    written = [
        plots.plot_coverage(
            {name: curves[grid.key(name, n0, d0)] for name in grid.policies},
            dt,
            os.path.join(workdir, "coverage.png"),
            labels={  # each policy's discounted coverage, and the paper's where it has one
                name: f"{plots.policy_label(name)}: {row['discounted_coverage']:.3f}"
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
    ]
    if len(grid.scenarios) > 1:
        written += scenario_figures(curves, grid, dt, workdir)
    if len(grid.n_agents) > 1:
        written.append(
            plots.plot_coverage_by(
                {
                    name: {f"N={n}": curves[grid.key(name, n, d0)] for n in grid.n_agents}
                    for name in grid.policies
                },
                dt,
                os.path.join(workdir, "coverage_by_n.png"),
                title=f"coverage by team size, ρ={d0:g}",
                legend_title="team size",
            )
        )
    if len(grid.densities) > 1:
        written.append(
            plots.plot_coverage_by(
                {
                    name: {f"ρ={d:g}": curves[grid.key(name, n0, d)] for d in grid.densities}
                    for name in grid.policies
                },
                dt,
                os.path.join(workdir, "coverage_by_density.png"),
                title=f"coverage by density, N={n0}",
                legend_title="density",
            )
        )
    if grid.is_grid:
        written.append(
            plots.plot_heatmap(
                {
                    name: grid_values(rows, grid, name, "discounted_coverage")
                    for name in grid.policies
                },
                grid.n_agents,
                grid.densities,
                os.path.join(workdir, "coverage_heatmap.png"),
                title="discounted coverage",
            )
        )
    if grid.is_grid and PAIRED_HEATMAP_REFERENCE in grid.policies:
        written.append(paired_heatmap(rows, grid, workdir))
    if len(grid.comm_intervals) > 1:
        written.append(
            plots.plot_delay(
                {
                    name: [
                        _lookup(rows, grid.key(name, n0, d0, comm_interval=c))
                        for c in grid.comm_intervals
                    ]
                    for name in grid.policies  # evaluation runs Δ > 0 for these only
                },
                os.path.join(workdir, "delay.png"),
                title=f"communication delay, N={n0}, ρ={d0:g}",
            )
        )
    return written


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
        plots.plot_coverage_by(
            {
                name: {s: curves[grid.key(name, n0, d0, scenario=s)] for s in grid.scenarios}
                for name in grid.policies
            },
            dt,
            os.path.join(workdir, "coverage_by_scenario.png"),
            title=f"coverage by start layout, N={n0}, ρ={d0:g}",
            legend_title="start layout",
        ),
        plots.plot_scenarios(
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
            row, ref = _lookup(rows, grid.key(name, n, d)), _lookup(rows, grid.key(reference, n, d))
            if row.get("paired_reference") != reference:
                if "per_simulation" not in row or "per_simulation" not in ref:
                    continue
                row = {**row, **paired_fields(row, ref, seed)}
            mean[r, c] = row[f"{metric}_paired_diff"]
            interval[:, r, c] = row[f"{metric}_paired_ci95"]
        deltas[name] = (mean, interval)
    return plots.plot_paired_heatmap(
        deltas,
        grid.n_agents,
        grid.densities,
        os.path.join(workdir, f"delta_vs_{reference}.png"),
        reference,
    )


def _mean_ci(row: dict, metric: str, digits: int) -> str:
    """'mean [low, high]', or the mean alone for a row written before the intervals."""
    text = f"{row[metric]:.{digits}f}"
    if metric + "_ci95" in row:
        low, high = row[metric + "_ci95"]
        text += f" [{low:.{digits}f}, {high:.{digits}f}]"
    return text


def format_scenarios(rows: Sequence[dict], grid: Grid) -> str:
    """Markdown table of every policy × scenario at the grid's center (N, ρ) and first
    interval: discounted coverage, then collisions, mean over simulations [95 % bootstrap
    interval of the mean, for rows that have it] ("—": the cell was not run, e.g. a
    density the scenario refuses)."""
    n0, d0 = grid.center
    head = ["policy"] + [f"`{s}`" for s in grid.scenarios]
    lines = [
        f"Discounted coverage / collisions, N = {n0}, ρ = {d0:g}; mean over simulations "
        "[95 % bootstrap interval of the mean].",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for name in grid.policies:
        cells = []
        for scenario in grid.scenarios:
            try:
                row = _lookup(rows, grid.key(name, n0, d0, scenario))
                cells.append(
                    f"{_mean_ci(row, 'discounted_coverage', 3)} / {_mean_ci(row, 'collisions', 1)}"
                )
            except KeyError:
                cells.append("—")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_tables_and_figures(
    rows: Sequence[dict], curves: dict, grid: Grid, dt: float, workdir: str
) -> None:
    """The figures of `write_figures`, for grids table2 and coverage_grid, and with several
    scenarios scenarios.md."""
    if len(grid.scenarios) > 1:
        with open(os.path.join(workdir, "scenarios.md"), "w") as f:
            f.write(format_scenarios(rows, grid))
    if grid.is_grid:
        write_grid_tables(
            rows,
            grid,
            workdir,
            "table2",
            "collisions_per_100",
            "Collisions per 100 robots (paper Table II)",
            2,
        )
        write_grid_tables(
            rows,
            grid,
            workdir,
            "coverage_grid",
            "discounted_coverage",
            "Discounted coverage (paper Fig. 6)",
            3,
        )
    write_figures(rows, curves, grid, dt, workdir)


def write_gif(
    name: str, params: WorldParams, positions: np.ndarray, goals: np.ndarray, workdir: str
) -> str:
    """One recorded simulation of a cell as `rollout_<name>.gif`.

    positions: `(T+1, N, 2)`; goals: `(N, 2)`.
    """
    return plots.animate_rollout(
        positions,
        goals,
        params.radius,
        params.coverage_radius,
        params.width,
        params.k,
        os.path.join(workdir, f"rollout_{name}.gif"),
        dt=params.dt,
        title=f"{plots.policy_label(name)} · N={params.n_agents} · ρ={params.density:g}",
    )


# --------------------------------------------------------------------------- files

RESULTS, CURVES = "results.json", "coverage.npz"
# What a killed run of an older version may leave besides `workdirs.clean_temporaries`'
# own: coverage.npz.tmp.
_TEMPORARIES = (RESULTS + ".tmp*", CURVES + ".tmp*")
# The fields of every row that the tables and figures read (older rows may lack the
# axes, `per_simulation` and the paired fields, docs/design.md §14).
REQUIRED_FIELDS = (
    "policy",
    "n_agents",
    "density",
    "num_sims",
    *(
        metric + suffix
        for metric in ("discounted_coverage", "collisions", "near_collisions", "collisions_per_100")
        for suffix in ("", "_std", "_ci95")
    ),
    "final_coverage",
    "solver_converged",
    "seconds",
    "compile_seconds",
)


class DamagedError(ValueError):
    """results.json or coverage.npz cannot be read as evaluate.py wrote them (one line)."""


@contextlib.contextmanager
def transaction(workdir: str, what: str):
    """A folder for the files of one commit, which replace `workdir`'s together when the
    block ends (`workdirs.staged`: uninterrupted, results.json last, so that whoever reads
    it finds its coverage.npz). If the block fails (a full disk), nothing in `workdir`
    changes, the folder is removed, and an OSError becomes one line naming `what` and the
    workdir."""
    try:
        with workdirs.staged(workdir, last=(RESULTS,)) as staging:
            yield staging
    except OSError as error:
        raise OSError(
            error.errno,
            f"workdir={workdir!r}: writing {what} failed ({error.strerror or error}); "
            f"nothing of it was written: the workdir holds what it held before",
        ) from None


def clean_temporaries(workdir: str) -> list[str]:
    """Removes what killed runs left in `workdir` (call it holding the workdir's lock):
    `workdirs.clean_temporaries`, and the temporaries of older versions; returns the paths
    removed."""
    return workdirs.clean_temporaries(workdir, _TEMPORARIES)


def set_aside(workdir: str) -> list[str]:
    """Renames results.json and coverage.npz of `workdir` to `<name>.damaged-<UTC time>`
    (never over an existing file); returns the new paths."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    moved = []
    for name in (RESULTS, CURVES):
        path = os.path.join(workdir, name)
        if not os.path.exists(path):
            continue
        target, i = f"{path}.damaged-{stamp}", 1
        while os.path.exists(target):
            target, i = f"{path}.damaged-{stamp}-{i}", i + 1
        os.replace(path, target)
        moved.append(target)
    return moved


def write_results(rows: Sequence[dict], curves: dict, config: dict, workdir: str) -> str:
    """Writes results.json, coverage.npz and table.md of `rows` into `workdir` (a
    `transaction`'s folder); returns the table.

    config: the `config` block of results.json (docs/design.md §14).
    """
    with open(os.path.join(workdir, RESULTS), "w") as f:
        json.dump({"rows": list(rows), "config": config}, f, indent=1)
    cells = [curves[row_key(r)] for r in rows]
    world = config["world"]
    np.savez(
        os.path.join(workdir, CURVES),
        policy=np.array([r["policy"] for r in rows]),
        n_agents=np.array([r["n_agents"] for r in rows]),
        density=np.array([r["density"] for r in rows]),
        scenario=np.array([row_value(r, "scenario") for r in rows]),
        comm_interval=np.array([row_value(r, "comm_interval") for r in rows]),
        mean=np.stack([mean for mean, _, _ in cells]),
        std=np.stack([std for _, std, _ in cells]),
        ci95=np.stack([ci95 for _, _, ci95 in cells]),
        time=world["dt"] * np.arange(world["horizon"] + 1),
    )
    table = format_table(rows)
    with open(os.path.join(workdir, "table.md"), "w") as f:
        f.write(table)
    return table


def load_results(workdir: str) -> dict:
    """The contents of `workdir`/results.json (`read_results`)."""
    return read_results(os.path.join(workdir, RESULTS))


def read_results(path: str) -> dict:
    """The contents of the results.json at `path`; DamagedError in one line naming the file
    (and the row and field) when it is not what evaluate.py writes (`_results_damage`)."""
    with open(path, "rb") as f:
        text = f.read()
    if not text.strip():
        raise DamagedError(f"{path}: damaged, an empty file (not the JSON of evaluate.py)")
    try:
        results = json.loads(text)
    except ValueError as error:  # JSONDecodeError, UnicodeDecodeError
        raise DamagedError(f"{path}: damaged, not JSON ({error})") from None
    damage = _results_damage(results)
    if damage:
        raise DamagedError(f"{path}: damaged, {damage}")
    return results


def _results_damage(results) -> str | None:
    """What keeps `results` from being the rows and config of evaluate.py, or None."""
    if not isinstance(results, dict):
        return f"a JSON {type(results).__name__}, not the object of rows and config of evaluate.py"
    for field, kind, what in (("rows", list, "a list"), ("config", dict, "an object")):
        if not isinstance(results.get(field), kind):
            return f"no field {field!r} ({what}) as evaluate.py writes"
    for field, kind, what in (("seed", int, "an integer"), ("world", dict, "an object")):
        if not isinstance(results["config"].get(field), kind):
            return f"no field config.{field} ({what}) as evaluate.py writes"
    for i, row in enumerate(results["rows"]):
        damage = _row_damage(row)
        if damage:
            return f"row {i} {damage}"
    return None


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _row_damage(row) -> str | None:
    """What keeps a row of results.json from being read (its fields, `REQUIRED_FIELDS`,
    and its per-simulation numbers), or None."""
    missing = [f for f in REQUIRED_FIELDS if not isinstance(row, dict) or f not in row]
    if missing:
        return f"has no field {missing[0]!r}"
    if not isinstance(row["policy"], str):
        return f"field 'policy' is {row['policy']!r}, not a policy's name"
    for field in ("n_agents", "num_sims", "num_seeds"):
        value = row.get(field, 1)
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            return f"field {field!r} is {value!r}, not an integer >= 1"
    if not (_is_number(row["density"]) and math.isfinite(row["density"]) and row["density"] > 0):
        return f"field 'density' is {row['density']!r}, not a positive number"
    return _per_simulation_damage(row) if "per_simulation" in row else None


def _per_simulation_damage(row: dict) -> str | None:
    """What is wrong with the row's per-simulation numbers: every `per_simulation_metrics`
    a list of num_sims finite numbers per seed (`per_world` reads them); or None."""
    if not isinstance(row["per_simulation"], dict):
        return "field 'per_simulation' is not an object of lists"
    count = row["num_sims"] * row.get("num_seeds", 1)
    for metric in per_simulation_metrics():
        if metric not in row["per_simulation"]:
            return f"has no field per_simulation.{metric}"
        values, where = row["per_simulation"][metric], f"field per_simulation.{metric}"
        if not isinstance(values, list):
            return f"{where} is {values!r}, not a list"
        if len(values) != count:
            return f"{where} holds {len(values)} values, not num_sims={row['num_sims']}" + (
                f" × num_seeds={row['num_seeds']}" if "num_seeds" in row else ""
            )
        for j, value in enumerate(values):
            if not (_is_number(value) and math.isfinite(value)):
                return f"{where}[{j}] is {value!r}, not a finite number"
    return None


def load_curves(workdir: str) -> dict:
    """row_key -> (mean, std, ci95) of c(t), from `workdir`/coverage.npz (files written
    before the scenario and comm_interval axes: their defaults), or None for a file
    written before the intervals (`ci95`); DamagedError in one line naming the file when
    it cannot be read."""
    path = os.path.join(workdir, CURVES)
    try:
        data = np.load(path)
        if "ci95" not in data:
            return None
        count = len(data["policy"])
        axes = [
            data[name] if name in data else [default] * count
            for name, default in AXIS_DEFAULTS.items()
        ]
        return {
            (str(p), int(n), float(d), str(s), float(c)): (m, sd, ci)
            for p, n, d, s, c, m, sd, ci in zip(
                data["policy"],
                data["n_agents"],
                data["density"],
                *axes,
                data["mean"],
                data["std"],
                data["ci95"],
                strict=True,
            )
        }
    except FileNotFoundError:
        raise DamagedError(f"{path}: missing beside results.json") from None
    except (zipfile.BadZipFile, EOFError, KeyError, TypeError, ValueError) as error:
        raise DamagedError(f"{path}: damaged ({type(error).__name__}: {error})") from None


def load_workdir(workdir: str) -> tuple[dict, dict]:
    """(results, curves) of an evaluation workdir, every row with its curve;
    DamagedError in one line naming the file otherwise."""
    curves = load_curves(workdir)  # first: rows before the intervals lack their fields
    if curves is None:
        raise ValueError(
            f"{os.path.join(workdir, CURVES)}: written before the 95 % intervals existed; "
            f"evaluate into a new workdir"
        )
    results = load_results(workdir)
    for i, row in enumerate(results["rows"]):
        if row_key(row) not in curves:
            raise DamagedError(
                f"{os.path.join(workdir, CURVES)}: damaged, no curve of row {i} of "
                f"results.json ({row['policy']} N={row['n_agents']} ρ={row['density']:g})"
            )
    return results, curves


def redraw_figures(workdir: str) -> list[str]:
    """Figs. 3–6 again from results.json and coverage.npz, without re-running anything."""
    results, curves = load_workdir(workdir)
    rows, world = results["rows"], results["config"]["world"]
    grid = Grid(
        policies=tuple(dict.fromkeys(r["policy"] for r in rows)),
        n_agents=tuple(world["n_agents"]),
        densities=tuple(world["density"]),
        scenarios=tuple(  # the default layout first, as evaluations list it
            sorted(world.get("scenario", [AXIS_DEFAULTS["scenario"]]), key=lambda s: s != "uniform")
        ),
        comm_intervals=tuple(world.get("comm_interval", [AXIS_DEFAULTS["comm_interval"]])),
    )
    with transaction(workdir, "the figures") as staging:
        written = write_figures(rows, curves, grid, world["dt"], staging)
    return [os.path.join(workdir, os.path.basename(path)) for path in written]

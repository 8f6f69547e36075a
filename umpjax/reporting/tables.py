"""The markdown (and CSV) tables of an evaluation: Table I of every row (`format_table`,
table.md), the grid tables (`write_grid_tables`: table2, coverage_grid), the scenarios
table, and the paper's Table II beside a run's (`format_paper_table2`); docs/design.md
§13–§15."""

from __future__ import annotations

import csv
import dataclasses
import os
from collections.abc import Sequence

import numpy as np

from umpjax.reporting import charts, stats
from umpjax.reporting.grid import AXES, AXIS_DEFAULTS, Grid, lookup, row_value
from umpjax.reporting.paper import PAPER_TABLE2, PAPER_TABLE2_NS
from umpjax.sim import metrics
from umpjax.sim.world import WorldParams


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
        cells = [row["policy"], charts.policy_label(row["policy"])]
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
    numbers = stats.per_simulation_metrics()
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
    """Markdown table of `name`'s collisions per 100 robots beside the paper's GNN (TD3)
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
        f"Collisions per 100 robots of {name} / the paper's GNN (TD3); rows ρ, columns N.",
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


def grid_values(
    rows: Sequence[dict], grid: Grid, name: str, metric: str, missing: float | None = None
) -> np.ndarray:
    """`metric` of policy `name` over the grid: `(len(densities), len(n_agents))`, rows ρ,
    columns N. A row without `metric` is a KeyError, or reads as `missing` when given (the
    paper's numbers, which only its own cells have)."""

    def value(row):
        return row[metric] if missing is None else row.get(metric, missing)

    return np.array(
        [[value(lookup(rows, grid.key(name, n, d))) for n in grid.n_agents] for d in grid.densities]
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
                    row = lookup(rows, grid.key(name, n, d))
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
                row = lookup(rows, grid.key(name, n0, d0, scenario))
                cells.append(
                    f"{_mean_ci(row, 'discounted_coverage', 3)} / {_mean_ci(row, 'collisions', 1)}"
                )
            except KeyError:
                cells.append("—")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_tables(rows: Sequence[dict], grid: Grid, workdir: str) -> None:
    """The tables of a whole evaluation beside table.md: for grids table2 and coverage_grid,
    and with several scenarios scenarios.md."""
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

"""What an evaluation writes and reads back, and the paper's numbers to set beside it.

The files of an evaluation workdir (docs/design.md §12–§14): `results.json` (the rows and
the config they were run with), `coverage.npz` (the c(t) curves), `table.md`, for grids
`table2.{md,csv}` (collisions per 100 robots) and `coverage_grid.{md,csv}`, the figures
(Figs. 3–6) and the animations. Nothing here runs a simulation: `umpjax.evaluation` runs
the cells and calls these writers, and `redraw_figures(workdir)` draws the figures again
from the files alone.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
from collections.abc import Sequence

import numpy as np

from umpjax import plots, workdirs
from umpjax.world import WorldParams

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


# A row's axes besides N and ρ, and their values in rows written before they existed.
AXIS_DEFAULTS = {"scenario": "uniform", "comm_interval": 0.0}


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


# --------------------------------------------------------------------------- tables


def _pm(row: dict, metric: str, digits: int) -> str:
    """'mean ± std [low, high]': the 95 % interval of the mean (docs/design.md §14)."""
    mean, std, (low, high) = row[metric], row[metric + "_std"], row[metric + "_ci95"]
    return f"{mean:.{digits}f} ± {std:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


_TABLE_METRICS = (  # (column, metric, paper key, digits)
    ("discounted coverage", "discounted_coverage", "paper_discounted_coverage", 3),
    ("collisions", "collisions", "paper_collisions", 2),
    ("near collisions", "near_collisions", "paper_near_collisions", 2),
    ("collisions / 100 robots", "collisions_per_100", "paper_collisions_per_100", 2),
)


def format_table(rows: Sequence[dict]) -> str:
    """Markdown table of all rows, mean ± std over simulations and the 95 % bootstrap
    interval of the mean; a paper column beside each metric for which some row has the
    paper's number."""
    axes = [a for a in AXIS_DEFAULTS if any(row_value(r, a) != AXIS_DEFAULTS[a] for r in rows)]
    head = ["policy", "N", "ρ", *[{"comm_interval": "Δ (s)"}.get(a, a) for a in axes], "sims"]
    for column, _, paper, _ in _TABLE_METRICS:
        head += [column] + (["paper"] if any(paper in row for row in rows) else [])
    head += ["solver converged", "seconds (run + compile)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [row["policy"], str(row["n_agents"]), f"{row['density']:g}"]
        cells += [f"{row_value(row, a):g}" if a == "comm_interval" else row[a] for a in axes]
        cells.append(str(row["num_sims"]))
        for _, metric, paper, digits in _TABLE_METRICS:
            cells.append(_pm(row, metric, digits))
            if any(paper in r for r in rows):
                cells.append(f"{row[paper]:.2f}" if paper in row else "—")
        cells += [
            f"{row['solver_converged']:.0%}",
            f"{row['seconds'] + row['compile_seconds']:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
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
    md = [
        f"# {title}",
        "",
        "Mean ± std over simulations [95 % bootstrap interval of the mean]; rows ρ "
        "(robots/m²), columns N.",
    ]
    with open(os.path.join(workdir, f"{stem}.csv"), "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["policy", "density"] + [f"N={n}" for n in grid.n_agents])
        for name in grid.policies:
            md += [
                "",
                f"## {name}",
                "",
                "| ρ \\ N | " + " | ".join(map(str, grid.n_agents)) + " |",
                "|" + "---|" * (len(grid.n_agents) + 1),
            ]
            for d in grid.densities:
                cells, values = [], []
                for n in grid.n_agents:
                    row = _lookup(rows, grid.key(name, n, d))
                    cell = _pm(row, metric, digits)
                    if metric == "collisions_per_100" and "paper_collisions_per_100" in row:
                        cell += f" (paper {row['paper_collisions_per_100']:.2f})"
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
    written = [
        plots.plot_coverage(
            {name: curves[grid.key(name, n0, d0)] for name in grid.policies},
            dt,
            os.path.join(workdir, "coverage.png"),
            title=f"coverage, N={n0}, ρ={d0:g} ({rows[0]['num_sims']} simulations)",
        )
    ]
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
        title=f"{name} N={params.n_agents} ρ={params.density:g}",
    )


# --------------------------------------------------------------------------- files


def write_results(rows: Sequence[dict], curves: dict, config: dict, workdir: str) -> str:
    """results.json, coverage.npz and table.md of `rows` (each file replaced atomically);
    returns the table.

    config: the `config` block of results.json (docs/design.md §14).
    """
    workdirs.write_json_atomic(
        os.path.join(workdir, "results.json"), {"rows": list(rows), "config": config}
    )
    cells = [curves[row_key(r)] for r in rows]
    world = config["world"]
    path = os.path.join(workdir, "coverage.npz")
    with open(path + ".tmp", "wb") as f:
        np.savez(
            f,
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
    os.replace(path + ".tmp", path)
    table = format_table(rows)
    with open(os.path.join(workdir, "table.md"), "w") as f:
        f.write(table)
    return table


def load_results(workdir: str) -> dict:
    """The contents of `workdir`/results.json."""
    with open(os.path.join(workdir, "results.json")) as f:
        return json.load(f)


def load_curves(workdir: str) -> dict:
    """row_key -> (mean, std, ci95) of c(t), from `workdir`/coverage.npz (files written
    before the scenario and comm_interval axes: their defaults)."""
    data = np.load(os.path.join(workdir, "coverage.npz"))
    count = len(data["policy"])
    scenarios = data["scenario"] if "scenario" in data else [AXIS_DEFAULTS["scenario"]] * count
    intervals = (
        data["comm_interval"]
        if "comm_interval" in data
        else [AXIS_DEFAULTS["comm_interval"]] * count
    )
    return {
        (str(p), int(n), float(d), str(s), float(c)): (m, sd, ci)
        for p, n, d, s, c, m, sd, ci in zip(
            data["policy"],
            data["n_agents"],
            data["density"],
            scenarios,
            intervals,
            data["mean"],
            data["std"],
            data["ci95"],
        )
    }


def redraw_figures(workdir: str) -> list[str]:
    """Figs. 3–6 again from results.json and coverage.npz, without re-running anything."""
    results = load_results(workdir)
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
    return write_figures(rows, load_curves(workdir), grid, world["dt"], workdir)

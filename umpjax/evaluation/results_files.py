"""The files of an evaluation workdir and their checks: `results.json` (the rows and the
config they were run with), `coverage.npz` (the c(t) curves) and `table.md`, written
together (`transaction`) and read back (`load_workdir`, `read_results`: DamagedError in
one line for a file that is not what evaluate.py writes, with the old formats' shims);
`redraw_figures` draws the figures again from them alone (docs/design.md §13–§15)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
import zipfile
from collections.abc import Sequence

import numpy as np

from umpjax.policies import policy_names
from umpjax.reporting import figures, stats, tables
from umpjax.reporting.grid import AXIS_DEFAULTS, Grid, row_key, row_value
from umpjax.storage import workdirs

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
    table = tables.format_table(rows)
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
    for row in results["rows"]:  # an earlier version's names (gnn_rl): policy_names.RENAMED
        row["policy"] = policy_names.current(row["policy"])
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
    for metric in stats.per_simulation_metrics():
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
        written = figures.write_figures(rows, curves, grid, world["dt"], staging)
    return [os.path.join(workdir, os.path.basename(path)) for path in written]

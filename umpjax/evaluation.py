"""Evaluation of policies over cells (N, ρ): Tables I–II and Figs. 3–6 of the paper.

Every (policy, N, ρ) cell runs all its simulations as one jitted, vmapped rollout (in
chunks of `config.chunk`). The initial conditions of simulation i of a cell depend on
(seed, N, ρ, i) only, so all policies of a cell face the same worlds (a paired
comparison), and the first m simulations of a run are those of any run with more.

Outputs in `workdir` (docs/design.md §12, §14): `results.json`, `coverage.npz` (the c(t)
curves, so the figures can be redrawn without re-running), `table.md`, figures, and for
grids `table2.{md,csv}` (collisions per 100 robots) and `coverage_grid.{md,csv}`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
import time
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from umpjax import hparams, memory, plots, policies, rollout, workdirs
from umpjax.world import WorldParams

# policy name -> checkpoint stage
LEARNED = {"gnn": None, "gnn_il": "il", "gnn_rl": "rl", "gnn_apg": "apg"}
_ALLOWED = "lsap, capt, hop0, hopD (D >= 1, e.g. hop1), gnn, gnn_il, gnn_rl, gnn_apg"
_WORLD_FIELDS = tuple(f.name for f in dataclasses.fields(WorldParams)
                      if f.name not in ("n_agents", "density"))
_FIELDS = ("policies", "checkpoint", "n_agents", "density", "num_sims", "seed", "chunk",
           "gif", *_WORLD_FIELDS)
# The world's fields that shape a learned policy's input: the observation holds the k
# nearest goals and robots (docs/design.md §4); the radii, dt and the rest do not enter it.
SENSING_FIELDS = ("k",)
METRICS = ("discounted_coverage", "collisions", "near_collisions")

# Paper Table I (N=100, ρ=1, 50 simulations): discounted coverage, collisions, near.
PAPER_TABLE1 = {
    "LSAP": (0.84, 4.10, 42.80), "CAPT": (0.70, 0.00, 2.18),
    "GNN (IL)": (0.72, 45.20, 75.90), "GNN (RL)": (0.76, 0.02, 1.28),
    "0-Hop": (0.57, 10241.38, 10614.20), "1-Hop": (0.70, 40.90, 147.58),
}
# Paper Table II: GNN (RL) collisions per 100 robots, {ρ: values for N = 20..500}.
PAPER_TABLE2_NS = (20, 50, 100, 200, 500)
PAPER_TABLE2 = {
    0.2: (152.20, 119.56, 99.94, 72.45, 57.76), 0.5: (16.40, 10.08, 9.24, 8.30, 8.28),
    1.0: (0.20, 0.28, 0.00, 0.20, 0.89), 2.0: (0.40, 0.00, 0.50, 0.01, 0.04),
    5.0: (0.00, 0.04, 0.04, 0.04, 0.10),
}
_BASELINE_LABELS = {"lsap": "LSAP", "capt": "CAPT", "hop0": "0-Hop", "hop1": "1-Hop"}


# --------------------------------------------------------------------------- parsing


@dataclasses.dataclass(frozen=True)
class Plan:
    """A validated evaluation config: what to run, and the world of every cell."""

    policies: tuple[str, ...]
    n_agents: tuple[int, ...]
    densities: tuple[float, ...]
    num_sims: int
    seed: int
    chunk: int
    gif: bool
    checkpoint: str
    world: WorldParams  # n_agents and density are replaced per cell
    stages: dict  # learned policy name -> the checkpoint stage it loads ('il' or 'rl')

    @property
    def cells(self) -> list[tuple[int, float]]:
        return [(n, d) for n in self.n_agents for d in self.densities]

    @property
    def is_grid(self) -> bool:
        return len(self.n_agents) > 1 or len(self.densities) > 1

    def params(self, n_agents: int, density: float) -> WorldParams:
        return self.world.replace(n_agents=n_agents, density=density)


def _split(name: str, value) -> list[str]:
    if isinstance(value, (list, tuple)):
        items = [str(v).strip() for v in value]
    else:
        items = [s.strip() for s in str(value).split(",")]
    if not items or items == [""]:
        raise ValueError(f"{name}={value!r}: empty list; give comma-separated values")
    if "" in items:
        raise ValueError(f"{name}={value!r}: empty item in the comma-separated list")
    if len(set(items)) != len(items):
        raise ValueError(f"{name}={value!r}: a value appears twice")
    return items


def _parse_numbers(name: str, value, ok, expected: str) -> list[float]:
    out = []
    for item in _split(name, value):
        try:
            number = float(item)
        except ValueError:
            number = math.nan
        if not (math.isfinite(number) and ok(number)):
            raise ValueError(f"{name}={value!r}: {item!r} is not {expected}")
        out.append(number)
    if len(set(out)) != len(out):
        raise ValueError(f"{name}={value!r}: a value appears twice")
    return out


def parse_ints(name: str, value) -> tuple[int, ...]:
    """'20,50,100' (or 100, or [20, 50]) -> (20, 50, 100); ValueError naming the value."""
    return tuple(int(x) for x in _parse_numbers(
        name, value, float.is_integer,
        "an integer; expected comma-separated integers, e.g. 20,50,100"))


def parse_floats(name: str, value) -> tuple[float, ...]:
    """'0.5,1' (or 1.0, or [0.5, 1]) -> (0.5, 1.0); ValueError naming the value."""
    return tuple(_parse_numbers(
        name, value, lambda x: x > 0,
        "a positive number; expected comma-separated numbers, e.g. 0.5,1,2"))


def parse_policies(value) -> tuple[str, ...]:
    names = tuple(_split("policies", value))
    for name in names:
        if name not in ("lsap", "capt", "hop0") and name not in LEARNED \
                and not re.fullmatch(r"hop[1-9][0-9]*", name):
            raise ValueError(f"policies={value!r}: unknown policy {name!r}; allowed: "
                             f"{_ALLOWED}")
    return names


def _positive_int(config, name: str, default: int) -> int:
    value = config.get(name, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}={value!r}: must be an integer >= 1")
    return value


def _learned_stages(names: Sequence[str], checkpoint: str, world: WorldParams) -> dict:
    """Learned policy name -> its checkpoint stage; refuses a world whose sensing differs
    from the one the checkpoint was trained in."""
    learned = [n for n in names if n in LEARNED]
    if not learned:
        return {}
    if not checkpoint:
        raise ValueError(f"policies={','.join(names)!r}: {', '.join(learned)} "
                         f"{'needs' if len(learned) == 1 else 'need'} "
                         f"--config.checkpoint=DIR (the --workdir of a train.py run)")
    if not os.path.isdir(checkpoint):
        raise ValueError(f"checkpoint={checkpoint!r}: no such directory")
    from umpjax import checkpoints  # only learned policies need orbax

    try:
        trained = hparams.world_from_config(checkpoints.read_config(checkpoint).world)
    except (FileNotFoundError, AttributeError) as error:
        raise ValueError(f"checkpoint={checkpoint!r}: {error}") from None
    for field in SENSING_FIELDS:
        if getattr(world, field) != getattr(trained, field):
            raise ValueError(f"{field}={getattr(world, field)!r}: the policies in "
                             f"checkpoint={checkpoint!r} were trained with world.{field}="
                             f"{getattr(trained, field)!r}; evaluate with --config.{field}="
                             f"{getattr(trained, field)!r}")
    stages = {}
    for name in learned:
        try:
            stages[name] = LEARNED[name] or checkpoints.latest_stage(checkpoint)
        except FileNotFoundError as error:
            raise ValueError(str(error)) from None
        if not checkpoints.has_policy(checkpoint, stages[name]):
            raise ValueError(f"checkpoint={checkpoint!r}: policy {name} needs a "
                             f"'{stages[name]}' checkpoint, and there is none under "
                             f"{checkpoints.stage_dir(checkpoint, stages[name])}")
    return stages


def parse_config(config) -> Plan:
    """Validates an evaluation config (configs/evaluate.py) in one place.

    Every world of the grid is built here, so a bad N, ρ or k fails before anything runs.
    Raises ValueError with one line naming the bad value and what is allowed.
    """
    hparams.refuse_unknown("", config, _FIELDS)
    names = parse_policies(config.get("policies", "lsap,capt,hop0,hop1"))
    ns = parse_ints("n_agents", config.get("n_agents", "100"))
    densities = parse_floats("density", config.get("density", "1.0"))
    num_sims = _positive_int(config, "num_sims", 50)
    chunk = _positive_int(config, "chunk", 50)
    seed = config.get("seed", 0)
    hparams.check_seed("seed", seed)
    world = WorldParams.from_config(
        {name: config[name] for name in _WORLD_FIELDS if name in config}
        | {"n_agents": ns[0], "density": densities[0]})
    for n in ns:
        for density in densities:
            world.replace(n_agents=n, density=density)  # validates (raises ValueError)
    sims_per_call = _chunks(num_sims, chunk)[1]
    memory.check(memory.rollout_bytes(max(ns), sims_per_call, world.horizon),
                 f"n_agents={max(ns)}, horizon={world.horizon}: a compiled call of "
                 f"{sims_per_call} simulations", "n_agents, horizon or chunk")
    checkpoint = str(config.get("checkpoint", "") or "")
    return Plan(policies=names, n_agents=ns, densities=densities, num_sims=num_sims,
                seed=seed, chunk=chunk, gif=bool(config.get("gif", False)),
                checkpoint=checkpoint, world=world,
                stages=_learned_stages(names, checkpoint, world))


# --------------------------------------------------------------------------- running


def load_learned(plan: Plan) -> dict:
    """Learned policy name -> its `Policy`, loaded before any cell runs (a checkpoint that
    cannot be read, or holds non-finite parameters, is refused before any work)."""
    from umpjax import trained

    try:
        return {name: trained.load_policy(plan.checkpoint, stage)
                for name, stage in plan.stages.items()}
    except FileNotFoundError as error:
        raise ValueError(str(error)) from None


def cell_keys(seed: int, n_agents: int, density: float, count: int) -> jax.Array:
    """(count, 2) keys of simulations 0..count-1 of the cell (N, ρ); policy-independent."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), n_agents)
    key = jax.random.fold_in(key, int(round(density * 1_000_000)) % 2**32)
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(count, dtype=jnp.uint32))


def _chunks(num_sims: int, chunk: int) -> tuple[int, int]:
    """(number of calls, sims per call): equal calls, so the cell compiles once."""
    calls = math.ceil(num_sims / chunk)
    return calls, math.ceil(num_sims / calls)


@dataclasses.dataclass
class CellResult:
    """Per-simulation numbers of one cell, NumPy, leading dim num_sims."""

    summary: dict  # METRICS -> (S,)
    coverage: np.ndarray  # (S, T+1)
    policy_ok: np.ndarray  # (S,) bool
    seconds: float  # running the simulations, compile excluded
    compile_seconds: float
    positions: np.ndarray | None = None  # (T+1, N, 2) of simulation 0, if recorded
    goals: np.ndarray | None = None  # (N, 2) of simulation 0, if recorded


# Compiled cells, keyed by (policy name, its source, the cell's shape). Policies do not
# depend on the density, and the square's side enters the compiled rollout as a traced
# argument, so one compile serves every ρ of a team size. Baselines are pure functions of
# their name; learned policies are keyed by their checkpoint and stage and kept only for
# the duration of one `evaluate` call (a checkpoint may change between calls).
_COMPILED: dict = {}


def _compiled_cell(policy, params, keys, record: bool, cache_key, cache: dict):
    shape_params = params.replace(density=1.0)

    def simulate(keys, width):
        trajectory = rollout.rollout_batch(policy, keys, shape_params, record_positions=record,
                                           width=width)
        first = (trajectory.positions[0], trajectory.goals[0]) if record else None
        return (rollout.summarize(trajectory, shape_params), trajectory.coverage,
                trajectory.feasible, trajectory.policy_ok), first

    full_key = (cache_key, shape_params, keys.shape[0], record)
    if cache_key is not None and full_key in cache:
        return cache[full_key], 0.0
    start = time.perf_counter()
    compiled = jax.jit(simulate).lower(keys, jnp.float32(params.width)).compile()
    if cache_key is not None:
        cache[full_key] = compiled
    return compiled, time.perf_counter() - start


def run_cell(policy: policies.Policy, params: WorldParams, seed: int, num_sims: int,
             chunk: int, record_first: bool = False, cache_key=None,
             cache: dict | None = None) -> CellResult:
    """All simulations of one cell, compiled once and run in equal chunks.

    record_first: also return the positions of simulation 0 (for an animation).
    cache_key: a hashable name of `policy` under which to keep the compiled cell in
    `cache` (default: the module's cache of baselines).
    """
    calls, size = _chunks(num_sims, chunk)
    keys = cell_keys(seed, params.n_agents, params.density, calls * size)
    compiled, compile_seconds = _compiled_cell(
        policy, params, keys[:size], record_first, cache_key,
        _COMPILED if cache is None else cache)
    width = jnp.float32(params.width)
    start = time.perf_counter()
    outputs, first = [], None
    for i in range(calls):
        scores, recorded = jax.device_get(compiled(keys[i * size:(i + 1) * size], width))
        outputs.append(scores)
        first = recorded if i == 0 else first
    seconds = time.perf_counter() - start
    summary, coverage, feasible, policy_ok = jax.tree.map(
        lambda *xs: np.concatenate(xs)[:num_sims], *outputs)
    if not feasible.all():
        raise ValueError(
            f"density={params.density!r} (N={params.n_agents}): the initial positions of "
            f"{int((~feasible).sum())} of {num_sims} simulations could not be sampled "
            f"{params.min_separation} m apart; lower the density or min_separation")
    positions, goals = first if record_first else (None, None)
    return CellResult({m: np.asarray(summary[m], np.float64) for m in METRICS},
                      np.asarray(coverage, np.float64), np.asarray(policy_ok, bool),
                      seconds, compile_seconds, positions, goals)


def paper_reference(name: str, plan: Plan) -> str | None:
    """The paper's label of a policy ('GNN (RL)', '1-Hop', ...), or None."""
    if name in plan.stages:
        return f"GNN ({plan.stages[name].upper()})"
    return _BASELINE_LABELS.get(name)


def _paper_values(name: str, params: WorldParams, plan: Plan) -> dict:
    """The paper's numbers for this cell, where it has them (and the world is the default
    one, docs/design.md §3)."""
    label = paper_reference(name, plan)
    if label is None or params.replace(n_agents=100, density=1.0) != WorldParams():
        return {}
    out = {}
    if params.n_agents == 100 and params.density == 1.0 and label in PAPER_TABLE1:
        out.update(zip(("paper_discounted_coverage", "paper_collisions",
                        "paper_near_collisions"), PAPER_TABLE1[label]))
    if label == "GNN (RL)" and params.density in PAPER_TABLE2 \
            and params.n_agents in PAPER_TABLE2_NS:
        out["paper_collisions_per_100"] = \
            PAPER_TABLE2[params.density][PAPER_TABLE2_NS.index(params.n_agents)]
    if out:
        out["paper_reference"] = label
    return out


def make_row(name: str, params: WorldParams, plan: Plan, result: CellResult) -> dict:
    """One row of results.json (docs/design.md §14): the core fields first, then the extras."""
    row: dict[str, Any] = {"policy": name, "n_agents": params.n_agents,
                           "density": params.density, "num_sims": plan.num_sims}
    for metric in METRICS:
        row[metric] = float(np.mean(result.summary[metric]))
        row[f"{metric}_std"] = float(np.std(result.summary[metric]))  # over simulations
    per_100 = result.summary["collisions"] / (params.n_agents / 100)
    row["collisions_per_100"] = float(np.mean(per_100))
    row["collisions_per_100_std"] = float(np.std(per_100))
    row["final_coverage"] = float(np.mean(result.coverage[:, -1]))
    row["solver_converged"] = float(np.mean(result.policy_ok))
    row["seconds"] = round(result.seconds, 3)
    row["compile_seconds"] = round(result.compile_seconds, 3)
    row.update(_paper_values(name, params, plan))
    return row


# --------------------------------------------------------------------------- reports


def _pm(row: dict, metric: str, digits: int) -> str:
    return f"{row[metric]:.{digits}f} ± {row[metric + '_std']:.{digits}f}"


_TABLE_METRICS = (  # (column, metric, paper key, digits)
    ("discounted coverage", "discounted_coverage", "paper_discounted_coverage", 3),
    ("collisions", "collisions", "paper_collisions", 2),
    ("near collisions", "near_collisions", "paper_near_collisions", 2),
    ("collisions / 100 robots", "collisions_per_100", "paper_collisions_per_100", 2),
)


def format_table(rows: Sequence[dict]) -> str:
    """Markdown table of all rows, mean ± std over simulations; a paper column beside each
    metric for which some row has the paper's number."""
    head = ["policy", "N", "ρ", "sims"]
    for column, _, paper, _ in _TABLE_METRICS:
        head += [column] + (["paper"] if any(paper in row for row in rows) else [])
    head += ["solver converged", "seconds (run + compile)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [row["policy"], str(row["n_agents"]), f"{row['density']:g}",
                 str(row["num_sims"])]
        for _, metric, paper, digits in _TABLE_METRICS:
            cells.append(_pm(row, metric, digits))
            if any(paper in r for r in rows):
                cells.append(f"{row[paper]:.2f}" if paper in row else "—")
        cells += [f"{row['solver_converged']:.0%}",
                  f"{row['seconds'] + row['compile_seconds']:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _lookup(rows, name, n, density):
    for row in rows:
        if (row["policy"], row["n_agents"], row["density"]) == (name, n, density):
            return row
    raise KeyError((name, n, density))


def grid_values(rows: Sequence[dict], plan: Plan, name: str, metric: str) -> np.ndarray:
    """(len(densities), len(ns)) array of `metric` of policy `name`: rows ρ, columns N."""
    return np.array([[_lookup(rows, name, n, d)[metric] for n in plan.n_agents]
                     for d in plan.densities])


def write_grid_tables(rows: Sequence[dict], plan: Plan, workdir: str, stem: str,
                      metric: str, title: str, digits: int) -> None:
    """`stem`.md (one table per policy, rows ρ, columns N, mean ± std) and `stem`.csv."""
    md = [f"# {title}", "", "Mean ± std over simulations; rows ρ (robots/m²), columns N."]
    with open(os.path.join(workdir, f"{stem}.csv"), "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["policy", "density"] + [f"N={n}" for n in plan.n_agents])
        for name in plan.policies:
            md += ["", f"## {name}", "", "| ρ \\ N | " + " | ".join(map(str, plan.n_agents))
                   + " |", "|" + "---|" * (len(plan.n_agents) + 1)]
            for d in plan.densities:
                cells, values = [], []
                for n in plan.n_agents:
                    row = _lookup(rows, name, n, d)
                    cell = _pm(row, metric, digits)
                    if metric == "collisions_per_100" and "paper_collisions_per_100" in row:
                        cell += f" (paper {row['paper_collisions_per_100']:.2f})"
                    cells.append(cell)
                    values.append(f"{row[metric]:.{digits + 2}f}")
                md.append(f"| {d:g} | " + " | ".join(cells) + " |")
                out.writerow([name, f"{d:g}"] + values)
    with open(os.path.join(workdir, f"{stem}.md"), "w") as f:
        f.write("\n".join(md) + "\n")


def _closest(values: Sequence[float], target: float) -> float:
    return min(values, key=lambda v: abs(math.log(v / target)))


def write_figures(rows: Sequence[dict], curves: dict, plan: Plan, workdir: str) -> list[str]:
    """Fig. 3 for the N=100, ρ=1 cell (or the closest), Figs. 4–6 for grids."""
    dt = plan.world.dt
    n0, d0 = _closest(plan.n_agents, 100), _closest(plan.densities, 1.0)
    written = [plots.plot_coverage(
        {name: curves[name, n0, d0] for name in plan.policies}, dt,
        os.path.join(workdir, "coverage.png"),
        title=f"coverage, N={n0}, ρ={d0:g} ({plan.num_sims} simulations)")]
    if len(plan.n_agents) > 1:
        written.append(plots.plot_coverage_by(
            {name: {f"N={n}": curves[name, n, d0] for n in plan.n_agents}
             for name in plan.policies}, dt, os.path.join(workdir, "coverage_by_n.png"),
            title=f"coverage by team size, ρ={d0:g}"))
    if len(plan.densities) > 1:
        written.append(plots.plot_coverage_by(
            {name: {f"ρ={d:g}": curves[name, n0, d] for d in plan.densities}
             for name in plan.policies}, dt, os.path.join(workdir, "coverage_by_density.png"),
            title=f"coverage by density, N={n0}"))
    if plan.is_grid:
        written.append(plots.plot_heatmap(
            {name: grid_values(rows, plan, name, "discounted_coverage")
             for name in plan.policies}, plan.n_agents, plan.densities,
            os.path.join(workdir, "coverage_heatmap.png"), title="discounted coverage"))
    return written


def write_gif(name: str, params: WorldParams, result: CellResult, workdir: str) -> str:
    """The recorded simulation 0 of a cell as `rollout_<name>.gif`."""
    return plots.animate_rollout(
        result.positions, result.goals, params.radius, params.coverage_radius,
        params.width, params.k, os.path.join(workdir, f"rollout_{name}.gif"),
        dt=params.dt, title=f"{name} N={params.n_agents} ρ={params.density:g}")


def _row_key(row: dict) -> tuple:
    return row["policy"], row["n_agents"], row["density"]


def merge_rows(old: Sequence[dict], new: Sequence[dict]) -> list[dict]:
    """The rows of an earlier run with each (policy, N, ρ) that `new` has replaced in place,
    then `new`'s other rows."""
    fresh = {_row_key(row): row for row in new}
    merged = [fresh.pop(_row_key(row), row) for row in old]
    return merged + [row for row in new if _row_key(row) in fresh]


def _results_config(plan: Plan) -> dict:
    return {"seed": plan.seed, "world": dataclasses.asdict(plan.world)}


def previous_results(workdir: str, plan: Plan) -> tuple[list[dict], dict]:
    """(rows, curves) that earlier runs left in `workdir`, to be merged with this run's;
    ValueError in one line if they come from another seed, world or checkpoint."""
    path = os.path.join(workdir, "results.json")
    if not os.path.exists(path):
        return [], {}
    try:
        results = load_results(workdir)
        data = np.load(os.path.join(workdir, "coverage.npz"))
        curves = {(str(p), int(n), float(d)): (m, s) for p, n, d, m, s in zip(
            data["policy"], data["n_agents"], data["density"], data["mean"], data["std"])}
        before = {"seed": results["config"]["seed"], "world": {
            k: v for k, v in results["config"]["world"].items()
            if k not in ("n_agents", "density")}}
        rows = list(results["rows"])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{path}: not results of evaluate.py, or coverage.npz beside it "
                         f"is missing ({type(error).__name__}: {error}); use a new "
                         f"workdir") from None
    now = _results_config(plan)
    now["world"] = {k: v for k, v in now["world"].items() if k not in ("n_agents", "density")}
    changed = [f"{k}={now['world'][k]!r} (was {v!r})" for k, v in before["world"].items()
               if now["world"].get(k) != v]
    if before["seed"] != plan.seed:
        changed.insert(0, f"seed={plan.seed!r} (was {before['seed']!r})")
    old_checkpoint = results["config"].get("checkpoint", "")
    if plan.stages and old_checkpoint and old_checkpoint != plan.checkpoint:
        changed.append(f"checkpoint={plan.checkpoint!r} (was {old_checkpoint!r})")
    if changed:
        raise ValueError(f"workdir={workdir!r}: its results.json holds an evaluation with "
                         f"another config: {', '.join(changed)}; use a new workdir")
    return rows, curves


def write_results(rows: Sequence[dict], curves: dict, plan: Plan, workdir: str) -> str:
    """results.json, coverage.npz and table.md of `rows` (each file replaced atomically);
    returns the table."""
    config = _results_config(plan)
    config["world"] |= {"n_agents": sorted({r["n_agents"] for r in rows}),
                        "density": sorted({r["density"] for r in rows})}
    workdirs.write_json_atomic(os.path.join(workdir, "results.json"), {
        "rows": list(rows),
        "config": config | {"checkpoint": plan.checkpoint, "stages": plan.stages}})
    cells = [curves[_row_key(r)] for r in rows]
    path = os.path.join(workdir, "coverage.npz")
    with open(path + ".tmp", "wb") as f:
        np.savez(f, policy=np.array([r["policy"] for r in rows]),
                 n_agents=np.array([r["n_agents"] for r in rows]),
                 density=np.array([r["density"] for r in rows]),
                 mean=np.stack([mean for mean, _ in cells]),
                 std=np.stack([std for _, std in cells]),
                 time=plan.world.dt * np.arange(plan.world.horizon + 1))
    os.replace(path + ".tmp", path)
    table = format_table(rows)
    with open(os.path.join(workdir, "table.md"), "w") as f:
        f.write(table)
    return table


def _print(*args):
    print(*args, flush=True)


def evaluate(config, workdir: str, log=_print) -> dict:
    """Runs every (policy, N, ρ) cell of `config` and writes the reports into `workdir`.

    results.json, coverage.npz and table.md are rewritten after every cell, so a killed
    run keeps what it finished; rows of earlier runs in `workdir` are kept unless this
    run replaces their (policy, N, ρ). One run at a time holds the workdir. Returns the
    contents of results.json. Raises ValueError on a bad config.
    """
    plan = parse_config(config)
    learned_policies = load_learned(plan)
    with workdirs.lock(workdir):
        return _evaluate(plan, learned_policies, workdir, log)


def _evaluate(plan: Plan, learned_policies: dict, workdir: str, log) -> dict:
    earlier, curves = previous_results(workdir, plan)
    rows, learned_cells = [], {}
    total = len(plan.cells) * len(plan.policies)
    for cell, (n, density) in enumerate(plan.cells):
        params = plan.params(n, density)
        for name in plan.policies:
            record = plan.gif and cell == 0  # the animation reuses this cell's simulation 0
            learned = name in LEARNED
            policy = learned_policies[name] if learned else policies.baseline(name, params)
            result = run_cell(policy, params, plan.seed,
                              plan.num_sims, plan.chunk, record_first=record,
                              cache_key=(name, plan.checkpoint) if learned else name,
                              cache=learned_cells if learned else None)
            row = make_row(name, params, plan, result)
            rows.append(row)
            curves[name, n, density] = (result.coverage.mean(0), result.coverage.std(0))
            log(f"[{len(rows)}/{total}] {name} N={n} ρ={density:g} · {plan.num_sims} sims · "
                f"{result.seconds:.1f} s (+{result.compile_seconds:.1f} s compile) · "
                f"C={row['discounted_coverage']:.3f} · collisions={row['collisions']:.2f}")
            if row["solver_converged"] < 1:
                failed = round((1 - row["solver_converged"]) * plan.num_sims)
                log(f"WARNING: {name} N={n} ρ={density:g}: the assignment solver did not "
                    f"converge in {failed} of {plan.num_sims} simulations")
            if record:
                start = time.perf_counter()
                path = write_gif(name, params, result, workdir)
                log(f"    animation: {path} ({time.perf_counter() - start:.1f} s)")
            table = write_results(merge_rows(earlier, rows), curves, plan, workdir)

    if plan.is_grid:
        write_grid_tables(rows, plan, workdir, "table2", "collisions_per_100",
                          "Collisions per 100 robots (paper Table II)", 2)
        write_grid_tables(rows, plan, workdir, "coverage_grid", "discounted_coverage",
                          "Discounted coverage (paper Fig. 6)", 3)
    write_figures(rows, curves, plan, workdir)
    log("")
    log(table)
    log(f"wrote {os.path.abspath(workdir)}: results.json, coverage.npz, table.md, figures"
        + (", table2.md/csv, coverage_grid.md/csv" if plan.is_grid else ""))
    return load_results(workdir)


def load_results(workdir: str) -> dict:
    with open(os.path.join(workdir, "results.json")) as f:
        return json.load(f)


def redraw_figures(workdir: str) -> list[str]:
    """Figs. 3–6 again from results.json and coverage.npz, without re-running anything."""
    results = load_results(workdir)
    data = np.load(os.path.join(workdir, "coverage.npz"))
    rows = results["rows"]
    world = dict(results["config"]["world"])
    ns = tuple(world.pop("n_agents"))
    densities = tuple(world.pop("density"))
    names = tuple(dict.fromkeys(r["policy"] for r in rows))
    plan = Plan(policies=names, n_agents=ns, densities=densities,
                num_sims=rows[0]["num_sims"], seed=results["config"]["seed"], chunk=1,
                gif=False, checkpoint="", world=WorldParams(**world), stages={})
    curves = {(str(p), int(n), float(d)): (m, s) for p, n, d, m, s in zip(
        data["policy"], data["n_agents"], data["density"], data["mean"], data["std"])}
    return write_figures(rows, curves, plan, workdir)


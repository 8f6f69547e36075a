"""Evaluation of policies over cells (N, ρ, scenario, comm_interval): the runs behind
Tables I–II, Figs. 3–6, the scenarios table and the delay plot.

The settings are `umpjax.evaluation.params.EvalParams` (`default_config`, the
ConfigDict of configs/evaluate.py, holds their defaults); `parse_config` makes the run's
`Plan` of them, and `evaluate` runs every (policy, N, ρ) cell of it into a workdir. A cell
runs all its simulations as one jitted, vmapped rollout (in chunks of `chunk`). The
initial conditions of simulation i of a cell depend on (seed, N, ρ, i) only, so all
policies of a cell face the same worlds (a paired comparison), and the first m
simulations of a run are those of any run with more.

Each cell becomes one results.json row (docs/design.md §14) holding its per-simulation
metrics, merged with the rows that earlier runs left in the workdir; with
`reference` every other policy's row of a cell also holds the mean paired
difference to that policy on the same worlds and its bootstrap interval. After every cell
results.json, coverage.npz and table.md are committed together (`reporting.transaction`),
so a full disk or a kill leaves the workdir as the previous cell left it;
`umpjax.reporting.reporting` writes the files (§12) and can redraw the figures from them
alone.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from umpjax.evaluation import memory
from umpjax.evaluation.params import AXES, EvalParams, default_config  # noqa: F401 (its API)
from umpjax.learning import hparams
from umpjax.policies import policies, policy_names, rollout
from umpjax.reporting import reporting, stats
from umpjax.runtime import devices, progress
from umpjax.sim import metrics
from umpjax.sim.world import WorldParams
from umpjax.storage import workdirs

# The world's fields that shape a learned policy's input: the observation holds the k
# nearest goals and robots (docs/design.md §4); the radii, dt and the rest do not enter it.
SENSING_FIELDS = ("k",)


@dataclasses.dataclass(frozen=True)
class Plan:
    """A validated evaluation: what to run (the policies and the axes' values, its `grid`),
    and the world of every cell."""

    grid: reporting.Grid
    num_sims: int
    seed: int
    chunk: int
    gif: bool
    checkpoint: str  # resolved: absolute, symbolic links and trailing slash gone ('' none)
    world: WorldParams  # the axes' fields are replaced per cell
    stages: dict  # learned policy name -> the checkpoint stage it loads ('il', 'rl', ...)
    reference: str = ""  # the policy of the paired differences ('' none)

    def params(
        self, n_agents: int, density: float, scenario: str, comm_interval: float
    ) -> WorldParams:
        """The world of the cell (N, ρ, scenario, comm_interval)."""
        return self.world.replace(
            n_agents=n_agents, density=density, scenario=scenario, comm_interval=comm_interval
        )


def _learned_stages(names: Sequence[str], checkpoint: str, world: WorldParams) -> dict:
    """Learned policy name -> its checkpoint stage; refuses a world whose sensing differs
    from the one the checkpoint was trained in."""
    learned = [n for n in names if policy_names.is_learned(n)]
    if not learned:
        return {}
    if not checkpoint:
        raise ValueError(
            f"policies={','.join(names)!r}: {', '.join(learned)} "
            f"{'needs' if len(learned) == 1 else 'need'} "
            f"--config.checkpoint=DIR (the --workdir of a train.py run)"
        )
    if not os.path.isdir(checkpoint):
        raise ValueError(f"checkpoint={checkpoint!r}: no such directory")
    from umpjax.storage import checkpoints  # only learned policies need orbax

    try:
        trained = hparams.world_from_config(checkpoints.read_config(checkpoint).world)
    except (FileNotFoundError, AttributeError) as error:
        raise ValueError(f"checkpoint={checkpoint!r}: {error}") from None
    for field in SENSING_FIELDS:
        if getattr(world, field) != getattr(trained, field):
            raise ValueError(
                f"{field}={getattr(world, field)!r}: the policies in "
                f"checkpoint={checkpoint!r} were trained with world.{field}="
                f"{getattr(trained, field)!r}; evaluate with --config.{field}="
                f"{getattr(trained, field)!r}"
            )
    stages = {}
    first_seed = seed_workdirs(checkpoint)[0]
    for name in learned:
        try:
            stages[name] = policy_names.LEARNED[name] or checkpoints.latest_stage(first_seed)
        except FileNotFoundError as error:
            raise ValueError(str(error)) from None
        if not checkpoints.has_policy(first_seed, stages[name]):
            raise ValueError(
                f"checkpoint={checkpoint!r}: policy {name} needs a "
                f"'{stages[name]}' checkpoint, and there is none under "
                f"{checkpoints.stage_dir(first_seed, stages[name])}"
            )
    return stages


def seed_workdirs(checkpoint: str) -> list[str]:
    """The one-seed workdirs of a training workdir: itself, or its `seed_<seed>` ones when
    it was trained with `num_seeds` > 1 (docs/design.md §19)."""
    from umpjax.storage import checkpoints

    return checkpoints.seed_workdirs(checkpoint, checkpoints.read_config(checkpoint))


def parse_config(config) -> Plan:
    """The `Plan` of an evaluation: `config` an `EvalParams`, or a mapping of its fields
    (configs/evaluate.py) that is validated into one here (`EvalParams.from_config`); then
    the checkpoint of its learned policies and the memory of its cells. Raises ValueError
    with one line naming the bad value and what is allowed.
    """
    params = config if isinstance(config, EvalParams) else EvalParams.from_config(config)
    names, ns, world = params.policy_names, params.team_sizes, params.world
    num_sims, gif = params.num_sims, params.gif
    checkpoint = os.path.realpath(params.checkpoint) if params.checkpoint else ""
    stages = _learned_stages(names, checkpoint, world)
    seeds = len(seed_workdirs(checkpoint)) if stages else 1
    sims_per_call = _chunks(num_sims, params.chunk)[1]
    all_pairs = any(n in ("lsap", "capt") for n in names)
    call = memory.rollout_bytes(max(ns), sims_per_call, world.horizon, all_pairs) + (
        memory.trajectory_bytes(max(ns), sims_per_call, world.horizon) if gif else 0
    )
    memory.check(
        call,
        f"n_agents={max(ns)}, horizon={world.horizon}: a compiled call of "
        f"{sims_per_call} simulations",
        "n_agents, horizon or chunk",
    )
    rows = len(names) * len(ns) * len(params.densities) * len(params.scenarios)
    rows *= len(params.comm_intervals)
    memory.check(
        call + memory.evaluation_bytes(max(ns), num_sims * seeds, world.horizon, rows, gif),
        f"num_sims={num_sims}"
        + (f" of each of {seeds} seeds (num_seeds of the checkpoint)" if seeds > 1 else "")
        + f", horizon={world.horizon}, {rows} cells: the simulations' results, their "
        f"bootstrap" + (" and the animation" if gif else ""),
        "num_sims" + (", gif" if gif else "") + " or the number of cells",
    )
    return Plan(
        grid=reporting.Grid(names, ns, params.densities, params.scenarios, params.comm_intervals),
        num_sims=num_sims,
        seed=params.seed,
        chunk=params.chunk,
        gif=gif,
        checkpoint=checkpoint,
        world=world,
        stages=stages,
        reference=params.reference or "",
    )


# --------------------------------------------------------------------------- running


def load_learned(plan: Plan, log=None) -> dict:
    """Learned policy name -> (actor, its parameters, the epoch of its step) of each seed of
    the checkpoint, loaded before any cell runs (a checkpoint that cannot be read, or
    holds non-finite parameters, is refused before any work); `policies.delayed` makes
    the policy of a cell's comm_interval. A stage's newest finished step is loaded; `log`
    gets one line per policy saying which, and whether the checkpoint is still training."""
    from umpjax.storage import trained

    try:
        learned = {
            name: [
                (actor, params, record.get("epoch"))
                for actor, params, record in (
                    trained.load_actor_params(d, stage) for d in seed_workdirs(plan.checkpoint)
                )
            ]
            for name, stage in plan.stages.items()
        }
    except FileNotFoundError as error:
        raise ValueError(str(error)) from None
    owner = workdirs.lock_owner(plan.checkpoint) if learned else None
    training = owner is not None
    for name, seeds in learned.items() if log else ():
        log(
            f"{name}: {plan.stages[name]} epoch "
            f"{','.join(str(epoch) for _, _, epoch in seeds)} of {plan.checkpoint}"
            + (f" (still training, process {owner}: the newest finished step)" if training else "")
        )
    return learned


def cell_keys(seed: int, n_agents: int, density: float, count: int) -> jax.Array:
    """The keys of simulations 0..count-1 of the cell (N, ρ), `(count, 2)`; the same for
    every policy."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), n_agents)
    key = jax.random.fold_in(key, int(round(density * 1_000_000)) % 2**32)
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(count, dtype=jnp.uint32))


def _chunks(num_sims: int, chunk: int) -> tuple[int, int]:
    """(number of calls, sims per call): equal calls, so the cell compiles once, each a
    multiple of the device count (the simulations split over the devices; the extra ones
    of the last call are run and dropped)."""
    calls = math.ceil(num_sims / chunk)
    return calls, devices.round_up(math.ceil(num_sims / calls))


@dataclasses.dataclass
class CellResult:
    """Per-simulation numbers of one cell, NumPy arrays with a leading axis of num_sims."""

    summary: dict  # metric (`metrics.METRICS`) -> (S,)
    coverage: np.ndarray  # (S, T+1)
    policy_ok: np.ndarray  # (S,) bool
    seconds: float  # running the simulations, compile excluded
    compile_seconds: float
    positions: np.ndarray | None = None  # (T+1, N, 2) of simulation 0, if recorded
    goals: np.ndarray | None = None  # (N, 2) of simulation 0, if recorded
    seed_means: dict | None = None  # metric -> (seeds,): each seed's mean, if several


def pool_seeds(results: Sequence[CellResult]) -> CellResult:
    """The cell of several seeds' policies as one: their simulations side by side (S·sims),
    each seed's means kept (`seed_means`); one seed's result unchanged."""
    if len(results) == 1:
        return results[0]
    first = results[0]
    return CellResult(
        {m: np.concatenate([r.summary[m] for r in results]) for m in first.summary},
        np.concatenate([r.coverage for r in results]),
        np.concatenate([r.policy_ok for r in results]),
        sum(r.seconds for r in results),
        sum(r.compile_seconds for r in results),
        first.positions,
        first.goals,
        {m: np.array([np.mean(r.summary[m]) for r in results]) for m in first.summary},
    )


def seed_interval(means: np.ndarray) -> list[float]:
    """The 95 % t-interval of the mean over seeds of their means (S >= 2)."""
    from scipy import stats as scipy_stats  # a dependency of jax

    half = scipy_stats.t.ppf(0.975, len(means) - 1) * np.std(means, ddof=1) / np.sqrt(len(means))
    return [float(np.mean(means) - half), float(np.mean(means) + half)]


# Compiled cells, keyed by (policy, the cell's shape, the metrics it scores). Policies do
# not depend on the density, and the square's side enters the compiled rollout as a traced
# argument, so one compile serves every ρ of a team size. A baseline is a pure function of
# its name; a learned policy's parameters are an argument of its cell too, so one compile
# serves every checkpoint, stage and seed of the same actor (the key is the flax module,
# which compares by its fields).
_COMPILED: dict = {}


def _compiled_cell(policy, policy_params, params, keys, record: bool, cache_key):
    shape_params = params.replace(density=1.0)

    def simulate(keys, width, policy_params):
        trajectory = rollout.rollout_batch(
            policy(policy_params),
            devices.split(keys),
            shape_params,
            record_positions=record,
            width=width,
        )
        first = (trajectory.positions[0], trajectory.goals[0]) if record else None
        outputs = (
            rollout.summarize(trajectory, shape_params),
            trajectory.coverage,
            trajectory.feasible,
            trajectory.policy_ok,
        )
        return devices.replicate((outputs, first))

    full_key = (cache_key, shape_params, keys.shape[0], record, tuple(metrics.METRICS))
    if cache_key is not None and full_key in _COMPILED:
        return _COMPILED[full_key], 0.0
    start = time.perf_counter()
    width = devices.replicated(jnp.float32(params.width))
    compiled = jax.jit(simulate).lower(keys, width, policy_params).compile()
    if cache_key is not None:
        _COMPILED[full_key] = compiled
    return compiled, time.perf_counter() - start


def run_cell(
    policy: Callable[[Any], policies.Policy],
    params: WorldParams,
    seed: int,
    num_sims: int,
    chunk: int,
    record_first: bool = False,
    cache_key=None,
    policy_params: Any = (),
) -> CellResult:
    """All simulations of one cell, compiled once and run in equal chunks.

    policy: `policy(policy_params)` is the `Policy` (a learned one's parameters, () for a
    baseline), called inside the compiled cell. record_first: also return the positions
    of simulation 0 (for an animation). cache_key: a hashable name of `policy` under which
    to keep the compiled cell for later cells and calls (None: not kept).
    """
    calls, size = _chunks(num_sims, chunk)
    keys = devices.replicated(cell_keys(seed, params.n_agents, params.density, calls * size))
    policy_params = devices.replicated(policy_params)
    compiled, compile_seconds = _compiled_cell(
        policy, policy_params, params, keys[:size], record_first, cache_key
    )
    width = devices.replicated(jnp.float32(params.width))
    start = time.perf_counter()
    outputs, first = [], None
    for i in range(calls):
        batch = keys[i * size : (i + 1) * size]
        scores, recorded = jax.device_get(compiled(batch, width, policy_params))
        outputs.append(scores)
        first = recorded if i == 0 else first
    seconds = time.perf_counter() - start
    summary, coverage, feasible, policy_ok = jax.tree.map(
        lambda *xs: np.concatenate(xs)[:num_sims], *outputs
    )
    if not feasible.all():
        raise ValueError(
            f"density={params.density!r} (N={params.n_agents}): the initial positions of "
            f"{int((~feasible).sum())} of {num_sims} simulations could not be sampled "
            f"{params.min_separation} m apart; lower the density or min_separation"
        )
    positions, goals = first if record_first else (None, None)
    return CellResult(
        {m: np.asarray(summary[m], np.float64) for m in metrics.METRICS},
        np.asarray(coverage, np.float64),
        np.asarray(policy_ok, bool),
        seconds,
        compile_seconds,
        positions,
        goals,
    )


def make_row(
    name: str, params: WorldParams, plan: Plan, result: CellResult, epochs: Sequence = ()
) -> dict:
    """One row of results.json (docs/design.md §14): the core fields first, then the extras.

    epochs: of a learned policy, the epoch of each seed's step that was scored."""
    row: dict[str, Any] = {
        "policy": name,
        "n_agents": params.n_agents,
        "density": params.density,
        "scenario": params.scenario,
        "comm_interval": params.comm_interval,
        "num_sims": plan.num_sims,
    }
    per_simulation = dict(result.summary)
    per_simulation["collisions_per_100"] = result.summary["collisions"] / (params.n_agents / 100)
    for metric, values in per_simulation.items():
        row[metric] = float(np.mean(values))
        row[f"{metric}_std"] = float(np.std(values))  # over simulations
    for metric, values in per_simulation.items():  # after the means: the core stays first
        row[f"{metric}_ci95"] = stats.bootstrap_ci95(values, plan.seed).tolist()
    row["final_coverage"] = float(np.mean(result.coverage[:, -1]))
    row["solver_converged"] = float(np.mean(result.policy_ok))
    if result.seed_means is not None:  # several seeds: means pooled over their simulations
        row["num_seeds"] = len(next(iter(result.seed_means.values())))
        for metric, means in result.seed_means.items():
            row[f"{metric}_seeds"] = [float(m) for m in means]
            row[f"{metric}_seed_ci95"] = seed_interval(means)
    row["seconds"] = round(result.seconds, 3)
    row["compile_seconds"] = round(result.compile_seconds, 3)
    label = policy_names.paper_label(name, plan.stages.get(name))
    row.update(reporting.paper_values(label, params))
    if name in plan.stages:
        row["stage"] = plan.stages[name]
        row["epoch"] = epochs[0]
        if len(epochs) > 1:
            row["epoch_seeds"] = list(epochs)
    per_simulation = dict(result.summary, final_coverage=result.coverage[:, -1])
    row["per_simulation"] = {
        m: [float(v) for v in per_simulation[m]] for m in reporting.per_simulation_metrics()
    }
    return row


def merge_rows(old: Sequence[dict], new: Sequence[dict]) -> list[dict]:
    """The rows of an earlier run with each (policy, N, ρ) that `new` has replaced in place,
    then `new`'s other rows."""
    fresh = {reporting.row_key(row): row for row in new}
    merged = [fresh.pop(reporting.row_key(row), row) for row in old]
    return merged + [row for row in new if reporting.row_key(row) in fresh]


def results_config(plan: Plan, rows: Sequence[dict], earlier: dict) -> dict:
    """The `config` block of results.json (docs/design.md §14) for `rows` run by `plan`
    after the `earlier` config block of the workdir ({} if none): the world's axes (N, ρ,
    scenario, comm_interval) are the sorted lists of the rows', the stages those of the
    earlier block updated with this run's, the reference this run's or else the earlier
    one."""
    world = dataclasses.asdict(plan.world) | {
        axis: sorted({reporting.row_value(r, axis) for r in rows}) for axis in AXES
    }
    return {
        "seed": plan.seed,
        "world": world,
        # the training of the learned rows: this run's (checked to be the earlier one), or
        # the earlier one when this run has no learned policy
        "checkpoint": plan.checkpoint
        if plan.stages
        else earlier.get("checkpoint", plan.checkpoint),
        "stages": earlier.get("stages", {}) | plan.stages,
        "reference": _reference(plan, earlier),
    }


def _reference(plan: Plan, earlier: dict) -> str:
    """The reference of the workdir's paired differences: this run's, else the earlier."""
    return plan.reference or earlier.get("reference", "")


def previous_results(workdir: str, plan: Plan, log) -> tuple[list[dict], dict, dict]:
    """(rows, curves, config block) that earlier runs left in `workdir`, to be merged with
    this run's; ValueError in one line if they come from another seed, world or
    checkpoint. Damaged files (`reporting.DamagedError`) are set aside as
    `<name>.damaged-<time>`, with one line to `log`, and the run starts the workdir afresh."""
    if not os.path.exists(os.path.join(workdir, reporting.RESULTS)):
        return [], {}, {}
    try:
        results, curves = reporting.load_workdir(workdir)
    except reporting.DamagedError as error:
        moved = reporting.set_aside(workdir)
        log(f"warning: {error}; moved to {', '.join(moved)}: this run starts the workdir afresh")
        return [], {}, {}
    before = results["config"]
    now = dataclasses.asdict(plan.world)
    changed = [
        f"{k}={now[k]!r} (was {v!r})"
        for k, v in before["world"].items()
        if k not in AXES and now.get(k) != v
    ]
    if before["seed"] != plan.seed:
        changed.insert(0, f"seed={plan.seed!r} (was {before['seed']!r})")
    old_checkpoint = before.get("checkpoint", "")
    if plan.stages and old_checkpoint:
        if not os.path.isabs(old_checkpoint):
            changed.append(
                f"checkpoint={plan.checkpoint!r} (was recorded as typed, {old_checkpoint!r}, "
                f"relative to a directory unknown now)"
            )
        elif os.path.realpath(old_checkpoint) != plan.checkpoint:
            changed.append(f"checkpoint={plan.checkpoint!r} (was {old_checkpoint!r})")
    if changed:
        raise ValueError(
            f"workdir={workdir!r}: its results.json holds an evaluation with "
            f"another config: {', '.join(changed)}; use a new workdir"
        )
    return list(results["rows"]), curves, before


def _cell_policy(source, params: WorldParams) -> Callable[[Any], policies.Policy]:
    """`run_cell`'s policy: of a baseline's name, or of a learned policy's actor (its
    parameters given to the cell, its messages delayed by the cell's comm_interval)."""
    if isinstance(source, str):
        return lambda _: policies.baseline(source, params)
    return lambda actor_params: policies.delayed(source, actor_params, params.comm_steps)


def _print(*args):
    if devices.is_writer():  # every process of a multi-process run evaluates
        print(*args, flush=True)


def evaluate(config, workdir: str, log=_print) -> dict:
    """Runs every (policy, N, ρ) cell of `config` (an `EvalParams`, or a mapping of its
    fields: `parse_config`) and writes the reports into `workdir`.

    results.json, coverage.npz and table.md are rewritten after every cell, so a killed
    run keeps what it finished; rows of earlier runs in `workdir` are kept unless this
    run replaces their (policy, N, ρ). One run at a time holds the workdir. Returns the
    contents of results.json. Raises ValueError on a bad config.
    """
    plan = parse_config(config)
    learned_policies = load_learned(plan, log)
    with workdirs.lock(workdir, hold=devices.is_writer()):
        if devices.is_writer():
            return _evaluate(plan, learned_policies, workdir, log)
        # The other processes of a multi-process run compute the same cells with process 0
        # and write nothing of their own.
        with tempfile.TemporaryDirectory() as scratch:
            return _evaluate(plan, learned_policies, scratch, log)


def _evaluate(plan: Plan, learned_policies: dict, workdir: str, log) -> dict:
    for path in reporting.clean_temporaries(workdir):  # the lock is ours: nobody writes them
        log(f"removed {path}, left by a run that was killed")
    merged, curves, earlier_config = previous_results(workdir, plan, log)
    reference = _reference(plan, earlier_config)
    if reference != earlier_config.get("reference", ""):  # else the rows hold its fields
        merged = reporting.with_paired(merged, reference, plan.seed)
    rows = []
    grid = plan.grid
    total = len(grid.cells) * len(grid.policies)
    # The bar on process 0 only: every process of a multi-process run evaluates; it counts
    # all cells of the 4-axis grid.
    with progress.Bar("evaluation", total, 0, "cells", enabled=devices.is_writer()) as bar:
        for cell, axes in enumerate(grid.cells):
            params = plan.params(*axes)
            n, density = params.n_agents, params.density
            for name in grid.policies:
                record = plan.gif and cell == 0  # the animation reuses this cell's simulation 0
                if policy_names.is_learned(name):  # (actor, its parameters) of each seed
                    seeds = [(actor, params) for actor, params, _ in learned_policies[name]]
                    epochs = [epoch for _, _, epoch in learned_policies[name]]
                else:
                    seeds, epochs = [(name, ())], []
                result = pool_seeds(
                    [
                        run_cell(
                            _cell_policy(source, params),
                            params,
                            plan.seed,
                            plan.num_sims,
                            plan.chunk,
                            record_first=record and i == 0,
                            cache_key=source,
                            policy_params=policy_params,
                        )
                        for i, (source, policy_params) in enumerate(seeds)
                    ]
                )
                row = make_row(name, params, plan, result, epochs)
                rows.append(row)
                curves[reporting.row_key(row)] = (
                    result.coverage.mean(0),
                    result.coverage.std(0),
                    stats.bootstrap_ci95(result.coverage, plan.seed),
                )
                where = (f" {params.scenario}" if len(grid.scenarios) > 1 else "") + (
                    f" Δ={params.comm_interval:g} s" if len(grid.comm_intervals) > 1 else ""
                )
                log(
                    f"[{len(rows)}/{total}] {name} N={n} ρ={density:g}{where} · "
                    f"{plan.num_sims} sims · "
                    f"{result.seconds:.1f} s (+{result.compile_seconds:.1f} s compile) · "
                    f"C={row['discounted_coverage']:.3f} · collisions={row['collisions']:.2f}"
                    + (
                        f" · {row['num_seeds']} seeds, C 95% interval {{:.3f}}–{{:.3f}}".format(
                            *row["discounted_coverage_seed_ci95"]
                        )
                        if "num_seeds" in row
                        else ""
                    )
                )
                if row["solver_converged"] < 1:
                    failed = round((1 - row["solver_converged"]) * len(result.policy_ok))
                    log(
                        f"WARNING: {name} N={n} ρ={density:g}{where}: the assignment solver did "
                        f"not converge in {failed} of {len(result.policy_ok)} simulations"
                    )
                # the paired fields of this cell's rows only: the others are unchanged
                merged = reporting.with_paired(
                    merge_rows(merged, [row]), reference, plan.seed, reporting.row_key(row)[1:]
                )
                config = results_config(plan, merged, earlier_config)
                # One commit per cell: its row, its curve, the table (and its animation).
                with reporting.transaction(
                    workdir, f"the results of {name} N={n} ρ={density:g}{where}"
                ) as staging:
                    table = reporting.write_results(merged, curves, config, staging)
                    start = time.perf_counter()
                    if record:
                        reporting.write_gif(name, params, result.positions, result.goals, staging)
                if record:
                    log(
                        f"    animation: {os.path.join(workdir, f'rollout_{name}.gif')} "
                        f"({time.perf_counter() - start:.1f} s)"
                    )
                bar.update(len(rows))

    fresh = {reporting.row_key(row) for row in rows}
    with reporting.transaction(workdir, "the tables and figures") as staging:
        reporting.write_tables_and_figures(
            [row for row in merged if reporting.row_key(row) in fresh],
            curves,
            grid,
            plan.world.dt,
            staging,
        )
    log("")
    log(table)
    log(
        f"wrote {os.path.abspath(workdir)}: results.json, coverage.npz, table.md, figures"
        + (", table2.md/csv, coverage_grid.md/csv" if grid.is_grid else "")
    )
    return reporting.load_results(workdir)

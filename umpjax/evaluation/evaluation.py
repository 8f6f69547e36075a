"""Evaluation of policies over cells (N, ρ, scenario, comm_interval): the runs behind
Tables I–II, Figs. 3–6, the scenarios table and the delay plot.

The settings are `umpjax.evaluation.params.EvalParams` (`default_config`, the
ConfigDict of configs/evaluate.py, holds their defaults); `plans.make_plan` makes the
run's `Plan` of them, and `evaluate` runs every (policy, N, ρ) cell of it into a workdir.
A cell runs all its simulations as one jitted, vmapped rollout (in chunks of `chunk`,
`cells.run_cell`). The initial conditions of simulation i of a cell depend on (seed, N,
ρ, i) only, so all policies of a cell face the same worlds (a paired comparison), and the
first m simulations of a run are those of any run with more.

Each cell becomes one results.json row (docs/design.md §14, `results.make_row`) holding
its per-simulation metrics, merged with the rows that earlier runs left in the workdir;
with `reference` every other policy's row of a cell also holds the mean paired
difference to that policy on the same worlds and its bootstrap interval. After every
cell results.json, coverage.npz and table.md are committed together
(`results_files.transaction`), so a full disk or a kill leaves the workdir as the previous
cell left it; `results_files` writes the files (§13) and can redraw the figures from them
alone, `umpjax.reporting` draws the tables, figures and animations.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from typing import Any

from umpjax.evaluation import cells, plans, results, results_files
from umpjax.evaluation.params import EvalParams
from umpjax.policies import policies, policy_names
from umpjax.reporting import figures, gifs, stats, tables
from umpjax.reporting.grid import row_key
from umpjax.runtime import devices, progress
from umpjax.sim.world import WorldParams
from umpjax.storage import workdirs


def _cell_policy(source, params: WorldParams) -> Callable[[Any], policies.Policy]:
    """`cells.run_cell`'s policy: of a baseline's name, or of a learned policy's actor (its
    parameters given to the cell, its messages delayed by the cell's comm_interval)."""
    if isinstance(source, str):
        return lambda _: policies.baseline(source, params)
    return lambda actor_params: policies.delayed(source, actor_params, params.comm_steps)


def _print(*args):
    if devices.is_writer():  # every process of a multi-process run evaluates
        print(*args, flush=True)


def evaluate(params: EvalParams, workdir: str, log=_print) -> dict:
    """Runs every (policy, N, ρ) cell of the validated settings `params` (a config is
    validated at the command line: `EvalParams.from_config`) and writes the reports into
    `workdir`.

    results.json, coverage.npz and table.md are rewritten after every cell, so a killed
    run keeps what it finished; rows of earlier runs in `workdir` are kept unless this
    run replaces their (policy, N, ρ). One run at a time holds the workdir. Returns the
    contents of results.json. Raises ValueError on bad settings (`plans.make_plan`).
    """
    plan = plans.make_plan(params)
    learned_policies = plans.load_learned(plan, log)
    with workdirs.lock(workdir, hold=devices.is_writer()):
        if devices.is_writer():
            return _evaluate(plan, learned_policies, workdir, log)
        # The other processes of a multi-process run compute the same cells with process 0
        # and write nothing of their own.
        with tempfile.TemporaryDirectory() as scratch:
            return _evaluate(plan, learned_policies, scratch, log)


def _run_policy(plan: plans.Plan, learned_policies: dict, name: str, params, record: bool):
    """(the cell's result, pooled over the policy's seeds; the epochs of their checkpoints)
    of policy `name` in the cell `params`; record: simulation 0 of the first seed keeps its
    positions (the animation)."""
    if policy_names.is_learned(name):  # (actor, its parameters) of each seed
        seeds = [(actor, actor_params) for actor, actor_params, _ in learned_policies[name]]
        epochs = [epoch for _, _, epoch in learned_policies[name]]
    else:
        seeds, epochs = [(name, ())], []
    result = cells.pool_seeds(
        [
            cells.run_cell(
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
    return result, epochs


def _log_row(log, done: str, cell: str, plan: plans.Plan, result, row: dict) -> None:
    """The line of a finished cell (`done`: '[3/12]', `cell`: 'capt N=100 ρ=1'), and a
    warning where the assignment solver did not converge in some simulation."""
    log(
        f"{done} {cell} · {plan.num_sims} sims · "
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
            f"WARNING: {cell}: the assignment solver did "
            f"not converge in {failed} of {len(result.policy_ok)} simulations"
        )


def _evaluate(plan: plans.Plan, learned_policies: dict, workdir: str, log) -> dict:
    for path in results_files.clean_temporaries(workdir):  # the lock is ours: nobody writes them
        log(f"removed {path}, left by a run that was killed")
    merged, curves, earlier_config = results.previous_results(workdir, plan)
    reference = results.paired_reference(plan, earlier_config)
    if reference != earlier_config.get("reference", ""):  # else the rows hold its fields
        merged = stats.with_paired(merged, reference, plan.seed)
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
                result, epochs = _run_policy(plan, learned_policies, name, params, record)
                row = results.make_row(name, params, plan, result, epochs)
                rows.append(row)
                curves[row_key(row)] = (
                    result.coverage.mean(0),
                    result.coverage.std(0),
                    stats.bootstrap_ci95(result.coverage, plan.seed),
                )
                where = (f" {params.scenario}" if len(grid.scenarios) > 1 else "") + (
                    f" Δ={params.comm_interval:g} s" if len(grid.comm_intervals) > 1 else ""
                )
                _log_row(
                    log,
                    f"[{len(rows)}/{total}]",
                    f"{name} N={n} ρ={density:g}{where}",
                    plan,
                    result,
                    row,
                )
                # the paired fields of this cell's rows only: the others are unchanged
                merged = stats.with_paired(
                    results.merge_rows(merged, [row]),
                    reference,
                    plan.seed,
                    row_key(row)[1:],
                )
                config = results.results_config(plan, merged, earlier_config)
                # One commit per cell: its row, its curve, the table (and its animation).
                with results_files.transaction(
                    workdir, f"the results of {name} N={n} ρ={density:g}{where}"
                ) as staging:
                    table = results_files.write_results(merged, curves, config, staging)
                    start = time.perf_counter()
                    if record:
                        gifs.write_gif(name, params, result.positions, result.goals, staging)
                if record:
                    log(
                        f"    animation: {os.path.join(workdir, f'rollout_{name}.gif')} "
                        f"({time.perf_counter() - start:.1f} s)"
                    )
                bar.update(len(rows))

    fresh = {row_key(row) for row in rows}
    with results_files.transaction(workdir, "the tables and figures") as staging:
        written = [row for row in merged if row_key(row) in fresh]
        tables.write_tables(written, grid, staging)
        figures.write_figures(written, curves, grid, plan.world.dt, staging)
    log("")
    log(table)
    log(
        f"wrote {os.path.abspath(workdir)}: results.json, coverage.npz, table.md, figures"
        + (", table2.md/csv, coverage_grid.md/csv" if grid.is_grid else "")
    )
    return results_files.load_results(workdir)

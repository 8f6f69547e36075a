"""The rows of results.json (docs/design.md §14): one per cell (`make_row`), merged with the
rows that earlier runs left in the workdir (`previous_results`, `merge_rows`), under the
config block they were run with (`results_config`)."""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from umpjax.evaluation import results_files
from umpjax.evaluation.cells import CellResult, seed_interval
from umpjax.evaluation.plans import Plan
from umpjax.policies import policy_names
from umpjax.reporting import paper, stats
from umpjax.reporting.grid import AXES, row_key, row_value
from umpjax.sim.world import WorldParams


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
    row.update(paper.paper_values(label, params))
    if name in plan.stages:
        row["stage"] = plan.stages[name]
        row["epoch"] = epochs[0]
        if len(epochs) > 1:
            row["epoch_seeds"] = list(epochs)
    per_simulation = dict(result.summary, final_coverage=result.coverage[:, -1])
    row["per_simulation"] = {
        m: [float(v) for v in per_simulation[m]] for m in stats.per_simulation_metrics()
    }
    return row


def merge_rows(old: Sequence[dict], new: Sequence[dict]) -> list[dict]:
    """The rows of an earlier run with each (policy, N, ρ) that `new` has replaced in place,
    then `new`'s other rows."""
    fresh = {row_key(row): row for row in new}
    merged = [fresh.pop(row_key(row), row) for row in old]
    return merged + [row for row in new if row_key(row) in fresh]


def results_config(plan: Plan, rows: Sequence[dict], earlier: dict) -> dict:
    """The `config` block of results.json (docs/design.md §14) for `rows` run by `plan`
    after the `earlier` config block of the workdir ({} if none): the world's axes (N, ρ,
    scenario, comm_interval) are the sorted lists of the rows', the stages those of the
    earlier block updated with this run's, the reference this run's or else the earlier
    one."""
    world = dataclasses.asdict(plan.world) | {
        axis: sorted({row_value(r, axis) for r in rows}) for axis in AXES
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
        "reference": paired_reference(plan, earlier),
    }


def paired_reference(plan: Plan, earlier: dict) -> str:
    """The reference of the workdir's paired differences: this run's, else the earlier."""
    return plan.reference or earlier.get("reference", "")


def _warn(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def previous_results(workdir: str, plan: Plan, warn=_warn) -> tuple[list[dict], dict, dict]:
    """(rows, curves, config block) that earlier runs left in `workdir`, to be merged with
    this run's; ValueError in one line if they come from another seed, world or
    checkpoint. Damaged files (`results_files.DamagedError`) are set aside as
    `<name>.damaged-<time>`, with one line to `warn` (stderr), and the run starts the
    workdir afresh."""
    if not os.path.exists(os.path.join(workdir, results_files.RESULTS)):
        return [], {}, {}
    try:
        results, curves = results_files.load_workdir(workdir)
    except results_files.DamagedError as error:
        moved = results_files.set_aside(workdir)
        warn(f"warning: {error}; moved to {', '.join(moved)}: this run starts the workdir afresh")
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

"""Confidence intervals of the numbers the tables report: a seeded percentile bootstrap of
the mean over simulations, and of the mean paired difference of two policies on the same
worlds (docs/design.md §14)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from umpjax.reporting.grid import row_key
from umpjax.sim import metrics

RESAMPLES = 10_000


def bootstrap_ci95(values, seed: int, resamples: int = RESAMPLES) -> np.ndarray:
    """The 95 % percentile-bootstrap interval of the mean over the leading axis.

    values: (S, ...) one entry per simulation -> (2, ...) [low, high]. The `resamples`
    resamples of the S simulations (with replacement) are drawn from
    `np.random.default_rng(seed)` as `integers(0, S, (resamples, S))`, so an interval is
    reproducible; each resample is counted instead of gathered, so a curve (S, T+1)
    needs no (resamples, S, T+1) array.
    """
    values = np.asarray(values, np.float64)
    count = values.shape[0]
    picks = np.random.default_rng(seed).integers(0, count, (resamples, count))
    times_picked = np.zeros((resamples, count))
    np.add.at(times_picked, (np.arange(resamples)[:, None], picks), 1.0)
    means = times_picked @ values.reshape(count, -1) / count
    return np.percentile(means, [2.5, 97.5], axis=0).reshape(2, *values.shape[1:])


def paired_difference(values, reference, seed: int, resamples: int = RESAMPLES):
    """(mean, [low, high]) of `values - reference`, one entry per simulation of the same
    worlds: the mean paired difference and its 95 % percentile-bootstrap interval
    (`bootstrap_ci95` of the differences, so the resamples pick whole pairs)."""
    differences = np.asarray(values, np.float64) - np.asarray(reference, np.float64)
    return float(np.mean(differences)), bootstrap_ci95(differences, seed, resamples).tolist()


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
        diff, ci95 = paired_difference(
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

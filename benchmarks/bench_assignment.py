"""Benchmark of LSAP solvers: ms per problem on paper instances (robots and goals uniform
in a 10 x 10 square, Euclidean cost), for several batch sizes and problem sizes.

    python benchmarks/bench_assignment.py [--quick] [--out benchmarks/results/assignment.json]

Solvers are registered in SOLVERS as `make(costs) -> run`, where `run()` solves the whole
batch once and blocks until done; `bench_solver` times any such entry (compile excluded,
median of repeats). The warm column is measured apart (`bench_warm`, with the code of
bench_rollout.py): `batch` real LSAP-expert rollouts of a world of n robots (density 1,
w = sqrt(n)), whose cost matrices are re-solved in order, each step warm-started from the
last, against scipy on the same matrices.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import numpy as np
import optax
from scipy.optimize import linear_sum_assignment

from bench_rollout import lsap_trajectories, warm_solves
from umpjax.sim.world import WorldParams
from umpjax.solver.assignment import auction


def paper_instances(batch: int, n: int, seed: int = 0) -> np.ndarray:
    """(batch, n, n) float32 Euclidean distances, robots and goals uniform in 10 x 10."""
    rng = np.random.default_rng(seed)
    robots = rng.uniform(0, 10, (batch, n, 2))
    goals = rng.uniform(0, 10, (batch, n, 2))
    return np.linalg.norm(robots[:, :, None] - goals[:, None], axis=-1).astype(np.float32)


def make_auction(costs):
    solve = jax.jit(lambda c: auction(c))
    costs = jax.device_put(costs)
    return lambda: jax.block_until_ready(solve(costs))


def make_hungarian(costs):
    # Keep BOTH outputs: for a square input the second one is constant, and keeping only
    # it lets XLA drop the whole solve.
    solve = jax.jit(jax.vmap(optax.assignment.hungarian_algorithm))
    costs = jax.device_put(costs)
    return lambda: jax.block_until_ready(solve(costs))


def make_scipy(costs):
    return lambda: [linear_sum_assignment(c) for c in costs]


def make_lapx(costs):
    import lap  # lapx, the optional extra `peers`

    return lambda: [lap.lapjv(c, return_cost=False) for c in costs]


def make_lapx_batch(costs):
    import lap

    threads = len(os.sched_getaffinity(0))
    return lambda: lap.lapjvx_batch(costs, return_cost=False, n_threads=threads)


SOLVERS = {
    "auction (cold)": make_auction,
    "optax hungarian": make_hungarian,
    "scipy loop": make_scipy,
    "lapx loop": make_lapx,
    "lapx batch": make_lapx_batch,
}
LAPX_MISSING = ""  # why lapx cannot run, said in one line by `main`
try:  # lapx (`pip install -e '.[peers]'`): without it, the other solvers
    import lap  # noqa: F401
except ImportError as error:
    LAPX_MISSING = f"lapx: not installed ({error}); its columns are left out"
    del SOLVERS["lapx loop"], SOLVERS["lapx batch"]


def bench_solver(make, costs, *, repeats: int, budget_s: float, estimate_ms=None):
    """Median ms per problem of `make(costs)()`, compile excluded.

    estimate_ms (ms per problem measured at a smaller batch) skips the cell up front if
    one solve of this batch would exceed budget_s. Otherwise the first call (compile +
    one solve) is timed, and repeats stop once budget_s is spent. Returns a dict with
    ms_per_problem (or None) and a status.
    """
    if estimate_ms is not None and estimate_ms * costs.shape[0] / 1e3 > budget_s:
        return {
            "ms_per_problem": None,
            "status": f"skipped (budget: est. {estimate_ms * costs.shape[0] / 1e3:.0f} s)",
        }
    t0 = time.perf_counter()
    run = make(costs)
    run()
    first = time.perf_counter() - t0
    if first > budget_s:
        return {"ms_per_problem": None, "status": f"skipped (budget: first call {first:.1f} s)"}
    times, cpu = [], []
    deadline = time.perf_counter() + budget_s
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        run()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        if time.perf_counter() > deadline:
            break
    ms = 1e3 * float(np.median(times)) / costs.shape[0]
    # On a shared machine the CPU time of this process is the work done; wall time also
    # counts the waiting for the cores.
    cpu_ms = 1e3 * float(np.median(cpu)) / costs.shape[0]
    return {"ms_per_problem": ms, "cpu_ms_per_problem": cpu_ms, "status": f"median of {len(times)}"}


WARM = "auction (warm, rollout)"
WARM_SCIPY = "scipy (same rollout matrices)"


def bench_warm(
    n: int, batch: int, *, repeats: int, budget_s: float, estimate_s=None, horizon: int = 200
) -> dict:
    """The warm-started auction on `batch` LSAP-expert rollouts of n robots, and scipy.

    estimate_s: wall seconds per (problem, step) of a smaller batch of the same n
    (rollout + both solvers, compile excluded); the horizon is then cut to fit budget_s,
    and the cell is skipped if fewer than 10 steps fit. The solves then get budget_s of
    their own (`warm_solves` may stop earlier than the horizon). Returns `warm_solves`'
    dict (ms_per_problem, scipy_ms_per_problem, steps, ...) with rollout_seconds and
    seconds_per_problem_step.
    """
    if estimate_s is not None:
        fit = int(budget_s / (estimate_s * batch))
        if fit < 10:
            return {
                "ms_per_problem": None,
                "scipy_ms_per_problem": None,
                "status": f"skipped (budget: est. {estimate_s * batch * horizon:.0f} s)",
            }
        horizon = min(horizon, fit)
    rollout = {}
    positions, goals = lsap_trajectories(
        WorldParams(n_agents=n, horizon=horizon), batch, timings=rollout
    )
    result = warm_solves(positions, goals, repeats=repeats, budget_s=budget_s)
    result["rollout_seconds"] = rollout
    result["seconds_per_problem_step"] = (
        rollout["run_seconds"] / horizon
        + (result["seconds"] - result["compile_seconds"]) / result["steps"]
    ) / batch
    return result


def auction_quality(costs):
    """Relative gap to scipy's optimum, and convergence, of the cold auction."""
    result = jax.jit(lambda c: auction(c))(costs)
    gaps = []
    for c, a in zip(costs.astype(np.float64), np.asarray(result.assignment)):
        r, col = linear_sum_assignment(c)
        opt = c[r, col].sum()
        gaps.append((c[np.arange(len(a)), a].sum() - opt) / opt)
    return {
        "max_rel_gap": float(max(gaps)),
        "all_converged": bool(result.converged.all()),
        "max_bids": int(result.iterations.max()),
        "mean_bids": float(result.iterations.mean()),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="batch 1 and 64, n 20 and 100")
    parser.add_argument("--out", default="benchmarks/results/assignment.json")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--budget",
        type=float,
        default=30.0,
        help="seconds per cell; a cell whose single solve is estimated "
        "(or measured) to take longer is skipped",
    )
    args = parser.parse_args()
    if LAPX_MISSING:
        print(LAPX_MISSING)

    batches = (1, 64) if args.quick else (1, 64, 512)
    sizes = (20, 100) if args.quick else (20, 100, 500)
    cells = []
    for n in sizes:
        for batch in batches:
            costs = paper_instances(batch, n)
            row = {"n": n, "batch": batch, "solvers": {}}
            for name, make in SOLVERS.items():
                smaller = [r["solvers"][name]["ms_per_problem"] for r in cells if r["n"] == n]
                skipped = bool(smaller) and smaller[-1] is None
                estimate = None if not smaller or skipped else smaller[-1]
                row["solvers"][name] = (
                    {"ms_per_problem": None, "status": "skipped (budget: smaller batch)"}
                    if skipped
                    else bench_solver(
                        make,
                        costs,
                        repeats=args.repeats,
                        budget_s=args.budget,
                        estimate_ms=estimate,
                    )
                )
                print(n, batch, name, row["solvers"][name], flush=True)
            smaller = [r["warm"] for r in cells if r["n"] == n]
            skipped = bool(smaller) and smaller[-1]["ms_per_problem"] is None
            row["warm"] = (
                {
                    "ms_per_problem": None,
                    "scipy_ms_per_problem": None,
                    "status": "skipped (budget: smaller batch)",
                }
                if skipped
                else bench_warm(
                    n,
                    batch,
                    repeats=args.repeats,
                    budget_s=args.budget,
                    estimate_s=smaller[-1]["seconds_per_problem_step"] if smaller else None,
                )
            )
            row["solvers"][WARM] = {
                "ms_per_problem": row["warm"]["ms_per_problem"],
                "status": row["warm"]["status"],
            }
            row["solvers"][WARM_SCIPY] = {
                "ms_per_problem": row["warm"]["scipy_ms_per_problem"],
                "status": row["warm"]["status"],
            }
            print(n, batch, "warm", row["warm"], flush=True)
            if batch == 64 and row["solvers"]["auction (cold)"]["ms_per_problem"] is not None:
                row["auction_quality"] = auction_quality(costs)
            cells.append(row)

    def fmt(cell):
        ms = cell["ms_per_problem"]
        return cell["status"] if ms is None else f"{ms:.3f}"

    columns = [*SOLVERS, WARM, WARM_SCIPY]
    lines = [
        "| n | batch | " + " | ".join(columns) + " | warm steps |",
        "|---|---|" + "---|" * (len(columns) + 1),
    ]
    for row in cells:
        lines.append(
            f"| {row['n']} | {row['batch']} | "
            + " | ".join(fmt(row["solvers"][k]) for k in columns)
            + f" | {row['warm'].get('steps', '-')} |"
        )
    print(
        "\nms per problem (median, compile excluded); cold columns: paper instances "
        "(w = 10); warm columns: steps 1..T of LSAP-expert rollouts (w = sqrt(n)), "
        "each warm-started from the last\n" + "\n".join(lines)
    )
    for row in cells:
        if "auction_quality" in row:
            print(f"n={row['n']} batch=64 auction quality: {row['auction_quality']}")

    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    meta = {
        "jax": jax.__version__,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "loadavg_at_end": os.getloadavg(),
        "quick": args.quick,
        "repeats": args.repeats,
        "budget_s": args.budget,
    }
    with open(args.out, "w") as f:
        json.dump({"meta": meta, "cells": cells, "table": "\n".join(lines)}, f, indent=2)


if __name__ == "__main__":
    main()

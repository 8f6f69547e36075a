"""LSAP-expert rollouts: umpjax (one compiled scan, vmapped) against the authors'
architecture (a NumPy world stepping in Python, scipy's LSAP re-solved every step), and
the warm-started auction on the matrices of a real rollout against a scipy loop.

    python benchmarks/bench_rollout.py [--sims 64] [--n 100] [--out FILE.json]

Both sides start from the same sampled worlds and score coverage and collisions every
step, so they do the same work; compile time is reported apart.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from umpjax.policies import policies
from umpjax.policies.rollout import rollout_batch, summarize
from umpjax.sim.neighbors import pairwise_distances
from umpjax.sim.world import WorldParams, reset
from umpjax.solver import assignment


def numpy_rollout(positions, goals, params: WorldParams):
    """One LSAP-expert simulation in NumPy + scipy; returns (discounted coverage, collisions)."""
    x = positions.copy()
    gamma_t = params.gamma ** np.arange(params.horizon + 1)
    covered, collisions = [], 0
    for t in range(params.horizon + 1):
        robot_d = cdist(x, x)
        collisions += int((robot_d[np.triu_indices(len(x), 1)] < 2 * params.radius).sum())
        covered.append(np.mean(cdist(goals, x).min(axis=1) < params.coverage_radius))
        if t == params.horizon:
            break
        _, cols = linear_sum_assignment(cdist(x, goals))
        offset = goals[cols] - x
        d = np.linalg.norm(offset, axis=1, keepdims=True)
        x = x + params.dt * offset / np.maximum(d, 1e-12) * np.minimum(
            params.max_speed, d / params.dt
        )
    return float(np.dot(gamma_t, covered) / gamma_t.sum()), collisions


def bench_rollouts(params: WorldParams, sims: int, repeats: int) -> dict:
    keys = jax.random.split(jax.random.PRNGKey(0), sims)
    policy = policies.lsap(params)
    run = jax.jit(lambda k: summarize(rollout_batch(policy, k, params), params))
    start = time.perf_counter()
    jax.block_until_ready(run(keys))
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        scores = jax.block_until_ready(run(keys))
        times.append(time.perf_counter() - start)
    umpjax_s = float(np.median(times))

    states = jax.device_get(jax.vmap(lambda k: reset(jax.random.split(k)[0], params))(keys))
    start = time.perf_counter()
    reference = [
        numpy_rollout(
            np.asarray(states.positions[i], np.float64),
            np.asarray(states.goals[i], np.float64),
            params,
        )
        for i in range(sims)
    ]
    numpy_s = time.perf_counter() - start
    robot_steps = sims * params.n_agents * params.horizon
    return {
        "sims": sims,
        "n_agents": params.n_agents,
        "horizon": params.horizon,
        "umpjax_seconds": umpjax_s,
        "umpjax_compile_seconds": compile_s,
        "numpy_scipy_seconds": numpy_s,
        "umpjax_robot_steps_per_s": robot_steps / umpjax_s,
        "numpy_scipy_robot_steps_per_s": robot_steps / numpy_s,
        "speedup": numpy_s / umpjax_s,
        "umpjax_discounted_coverage": float(np.mean(scores["discounted_coverage"])),
        "numpy_discounted_coverage": float(np.mean([r[0] for r in reference])),
    }


def lsap_trajectories(params: WorldParams, sims: int, seed: int = 1, timings=None):
    """Robot positions (sims, T+1, N, 2) and goals (sims, N, 2), as NumPy arrays, of
    `sims` LSAP-expert rollouts of umpjax (world of `params`, T = params.horizon).
    timings: optional dict, given "compile_seconds" and "run_seconds"."""
    keys = jax.random.split(jax.random.PRNGKey(seed), sims)
    policy = policies.lsap(params)
    start = time.perf_counter()
    run = (
        jax.jit(lambda k: rollout_batch(policy, k, params, record_positions=True))
        .lower(keys)
        .compile()
    )
    compiled = time.perf_counter()
    trajectory = jax.block_until_ready(run(keys))
    if timings is not None:
        timings.update(compile_seconds=compiled - start, run_seconds=time.perf_counter() - compiled)
    return np.asarray(trajectory.positions), np.asarray(trajectory.goals)


def warm_solves(
    positions, goals, *, budget_s: float = float("inf"), repeats: int = 3, block_bytes: int = 2**28
) -> dict:
    """The warm-started auction on the cost matrices D_ij = ||x_i(t) - g_j|| of recorded
    rollouts, against scipy on the same matrices.

    positions (S, T+1, N, 2), goals (S, N, 2). Step 0 is solved cold (untimed: that is the
    cold column); steps t = 1, 2, ... are solved in order, each batch of S problems
    warm-started from the prices and assignment of step t - 1, in one compiled scan per
    block of steps (blocks of equal length, each's costs at most about `block_bytes`;
    the remainder, fewer steps than blocks, is dropped). ms per problem = total solve time /
    (steps * S), median over repeats; scipy solves each matrix once. Blocks stop once
    budget_s (wall seconds of this function, compile included) is spent; `steps` says how
    many were measured.
    """
    start = time.perf_counter()
    sims, horizon, n = positions.shape[0], positions.shape[1] - 1, positions.shape[2]
    per_step = jax.vmap(pairwise_distances)  # (S, N, 2), (S, N, 2) -> (S, N, N)
    block_costs = jax.jit(jax.vmap(per_step, in_axes=(1, None)))  # -> (K, S, N, N)
    goals = jax.device_put(goals)
    n_blocks = -(-horizon // max(1, block_bytes // (sims * n * n * 4)))
    k = horizon // n_blocks  # steps per block; fewer than n_blocks steps are dropped

    def costs_of(b):
        return jax.block_until_ready(block_costs(positions[:, 1 + b * k : 1 + (b + 1) * k], goals))

    @jax.jit
    def solve_block(carry, costs):
        def body(carry, cost):
            result = assignment.auction(cost, init_prices=carry[0], init_assignment=carry[1])
            return (result.prices, result.assignment), (result.iterations, result.converged)

        return jax.lax.scan(body, carry, costs)

    first = jax.jit(lambda c: assignment.auction(c))(block_costs(positions[:, :1], goals)[0])
    carry0 = (first.prices, first.assignment)
    jax.block_until_ready(solve_block(carry0, costs_of(0)))  # compile
    compile_s = time.perf_counter() - start

    auction_s, scipy_s, iterations, converged, carry = 0.0, 0.0, [], [], carry0
    for b in range(n_blocks):  # first pass: both solvers, block by block, within budget
        costs = costs_of(b)
        t = time.perf_counter()
        carry, (its, conv) = jax.block_until_ready(solve_block(carry, costs))
        auction_s += time.perf_counter() - t
        iterations.append(np.asarray(its))
        converged.append(np.asarray(conv))
        host = np.asarray(costs).reshape(-1, n, n)
        t = time.perf_counter()
        for c in host:
            linear_sum_assignment(c)
        scipy_s += time.perf_counter() - t
        done = b + 1
        if time.perf_counter() - start > budget_s:
            break
    totals = [auction_s]
    for _ in range(repeats - 1):  # further passes of the auction over the same steps
        if time.perf_counter() - start > budget_s:
            break
        total, carry = 0.0, carry0
        for b in range(done):
            costs = costs_of(b)
            t = time.perf_counter()
            carry, _ = jax.block_until_ready(solve_block(carry, costs))
            total += time.perf_counter() - t
        totals.append(total)
    problems = done * k * sims
    iterations, converged = np.concatenate(iterations), np.concatenate(converged)
    auction_ms = 1e3 * float(np.median(totals)) / problems
    return {
        "sims": sims,
        "n": n,
        "steps": done * k,
        "problems": problems,
        "ms_per_problem": auction_ms,
        "scipy_ms_per_problem": 1e3 * scipy_s / problems,
        "ratio_scipy_over_auction": 1e3 * scipy_s / problems / auction_ms,
        "status": f"median of {len(totals)}, steps 1..{done * k}",
        "compile_seconds": compile_s,
        "seconds": time.perf_counter() - start,
        "mean_bids_per_step": float(np.mean(iterations)),
        "steps_with_no_bid": float(np.mean(iterations == 0)),
        "all_converged": bool(np.all(converged)),
    }


def bench_warm_solves(params: WorldParams, sims: int, repeats: int) -> dict:
    """`warm_solves` on the matrices of `sims` real LSAP-expert rollouts."""
    return warm_solves(*lsap_trajectories(params, sims), repeats=repeats)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sims", type=int, default=64)
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="benchmarks/results/rollout.json")
    args = parser.parse_args()
    params = WorldParams(n_agents=args.n)
    results = {
        "meta": {
            "jax": jax.__version__,
            "platform": platform.platform(),
            "device": jax.devices()[0].device_kind,
            "cpu_count": os.cpu_count(),
        },
        "rollout": bench_rollouts(params, args.sims, args.repeats),
        "warm_solves": bench_warm_solves(params, args.sims, args.repeats),
    }
    results["meta"]["loadavg_at_end"] = os.getloadavg()
    r, w = results["rollout"], results["warm_solves"]
    print(f"| LSAP-expert rollout, N={args.n}, {args.sims} sims | robot-steps/s | seconds |")
    print("|---|---|---|")
    print(
        f"| umpjax (jit, vmap, scan) | {r['umpjax_robot_steps_per_s']:,.0f} | "
        f"{r['umpjax_seconds']:.2f} (+{r['umpjax_compile_seconds']:.1f} compile) |"
    )
    print(
        f"| numpy + scipy loop | {r['numpy_scipy_robot_steps_per_s']:,.0f} | "
        f"{r['numpy_scipy_seconds']:.2f} |"
    )
    print(f"| speedup | {r['speedup']:.2f}x | |")
    print()
    print("| warm-started solve in a rollout | ms per problem |")
    print("|---|---|")
    print(f"| umpjax auction (warm) | {w['ms_per_problem']:.3f} |")
    print(f"| scipy linear_sum_assignment | {w['scipy_ms_per_problem']:.3f} |")
    print(
        f"(mean bids per step {w['mean_bids_per_step']:.1f}, steps with no bid "
        f"{w['steps_with_no_bid']:.0%}, all converged: {w['all_converged']})"
    )
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(results, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

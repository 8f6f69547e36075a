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
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from umpjax import assignment, policies
from umpjax.rollout import rollout_batch, summarize
from umpjax.world import WorldParams, pairwise_distances, reset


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
        x = x + params.dt * offset / np.maximum(d, 1e-12) * np.minimum(params.max_speed,
                                                                         d / params.dt)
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
    reference = [numpy_rollout(np.asarray(states.positions[i], np.float64),
                               np.asarray(states.goals[i], np.float64), params)
                 for i in range(sims)]
    numpy_s = time.perf_counter() - start
    robot_steps = sims * params.n_agents * params.horizon
    return {
        "sims": sims, "n_agents": params.n_agents, "horizon": params.horizon,
        "umpjax_seconds": umpjax_s, "umpjax_compile_seconds": compile_s,
        "numpy_scipy_seconds": numpy_s,
        "umpjax_robot_steps_per_s": robot_steps / umpjax_s,
        "numpy_scipy_robot_steps_per_s": robot_steps / numpy_s,
        "speedup": numpy_s / umpjax_s,
        "umpjax_discounted_coverage": float(np.mean(scores["discounted_coverage"])),
        "numpy_discounted_coverage": float(np.mean([r[0] for r in reference])),
    }


def bench_warm_solves(params: WorldParams, sims: int, repeats: int) -> dict:
    """Per-problem time of the warm-started auction over the cost matrices of real LSAP
    rollouts (re-solving the sequence, each step warm-started from the last), against
    scipy on the same matrices."""
    keys = jax.random.split(jax.random.PRNGKey(1), sims)
    policy = policies.lsap(params)
    trajectory = jax.jit(lambda k: rollout_batch(policy, k, params, record_positions=True))(keys)
    positions, goals = np.asarray(trajectory.positions), np.asarray(trajectory.goals)
    costs = jax.vmap(jax.vmap(pairwise_distances, in_axes=(0, None)))(
        jnp.asarray(positions), jnp.asarray(goals))  # (sims, T+1, N, N)

    def solve_sequence(costs):
        first = assignment.auction(costs[:, 0])

        def body(carry, cost):
            prices, assign = carry
            result = assignment.auction(cost, init_prices=prices, init_assignment=assign)
            return (result.prices, result.assignment), (result.iterations, result.converged)

        return jax.lax.scan(body, (first.prices, first.assignment),
                            jnp.swapaxes(costs[:, 1:], 0, 1))[1]

    run = jax.jit(solve_sequence)
    iterations, converged = jax.block_until_ready(run(costs))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(run(costs))
        times.append(time.perf_counter() - start)
    problems = sims * params.horizon
    host_costs = np.asarray(costs[:, 1:])
    start = time.perf_counter()
    for s in range(sims):
        for t in range(params.horizon):
            linear_sum_assignment(host_costs[s, t])
    scipy_s = time.perf_counter() - start
    auction_ms = float(np.median(times)) / problems * 1e3
    return {
        "sims": sims, "n": params.n_agents, "problems": problems,
        "auction_warm_ms_per_problem": auction_ms,
        "scipy_ms_per_problem": scipy_s / problems * 1e3,
        "ratio_scipy_over_auction": scipy_s / problems * 1e3 / auction_ms,
        "mean_bids_per_step": float(np.mean(iterations)),
        "steps_with_no_bid": float(np.mean(np.asarray(iterations) == 0)),
        "all_converged": bool(np.all(converged)),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sims", type=int, default=64)
    parser.add_argument("--n", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="benchmarks/results/rollout.json")
    args = parser.parse_args()
    params = WorldParams(n_agents=args.n)
    results = {"meta": {"jax": jax.__version__, "platform": platform.platform(),
                        "device": jax.devices()[0].device_kind, "cpu_count": os.cpu_count()},
               "rollout": bench_rollouts(params, args.sims, args.repeats),
               "warm_solves": bench_warm_solves(params, args.sims, args.repeats)}
    results["meta"]["loadavg_at_end"] = os.getloadavg()
    r, w = results["rollout"], results["warm_solves"]
    print("| LSAP-expert rollout, N=%d, %d sims | robot-steps/s | seconds |" % (args.n, args.sims))
    print("|---|---|---|")
    print(f"| umpjax (jit, vmap, scan) | {r['umpjax_robot_steps_per_s']:,.0f} | "
          f"{r['umpjax_seconds']:.2f} (+{r['umpjax_compile_seconds']:.1f} compile) |")
    print(f"| numpy + scipy loop | {r['numpy_scipy_robot_steps_per_s']:,.0f} | "
          f"{r['numpy_scipy_seconds']:.2f} |")
    print(f"| speedup | {r['speedup']:.2f}x | |")
    print()
    print("| warm-started solve in a rollout | ms per problem |")
    print("|---|---|")
    print(f"| umpjax auction (warm) | {w['auction_warm_ms_per_problem']:.3f} |")
    print(f"| scipy linear_sum_assignment | {w['scipy_ms_per_problem']:.3f} |")
    print(f"(mean bids per step {w['mean_bids_per_step']:.1f}, steps with no bid "
          f"{w['steps_with_no_bid']:.0%}, all converged: {w['all_converged']})")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(results, f, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

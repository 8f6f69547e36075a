"""Scaling with the team size N: time per simulated step and peak memory of one simulation
for the shipped GNN policy, hop1, LSAP and CAPT, N = 100 … 10,000 at ρ = 1, with the
fitted exponent k of time ∝ N^k; and the world's neighbour search (sensing and scores of
one step) on all-pairs against the cell list, which decides `CELL_LIST_MIN_N`; and the
cell list's kNN at `--knn_sizes` (up to 10⁶), with the rows each of its passes took.

    python benchmarks/bench_scaling.py [--max_n 10000] [--steps 20] [--budget 150]
        [--knn_sizes 10000,100000] [--out FILE.json]

A step is what `rollout.rollout` does per step: sense (kNN), act, move, score (coverage
and collision counts); its time is that of a `steps`-step rollout started from the
policy's carry, over steps, compile excluded, median of `--repeats`. The policy's `init`
(LSAP's and CAPT's cold solve at t = 0) is timed apart, and so is the start sampler
(`world.reset` of one simulation, all-pairs against the hashed grid it uses from
`CELL_LIST_MIN_N`). `--max_n 2000` keeps the run to a
few minutes. Peak memory is XLA's buffer assignment of the compiled
rollout (arguments + outputs + temporaries). A policy stops growing N when the predicted
running time (compile excluded) of its next size exceeds `--budget` seconds.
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

from umpjax.learning import trained
from umpjax.policies import policies, rollout
from umpjax.sim import neighbors
from umpjax.sim.world import WorldParams, reset, sense

SHIPPED = os.path.join(os.path.dirname(__file__), os.pardir, "pretrained", "edge")
SIZES = (100, 200, 500, 1000, 2000, 5000, 10000)
# How a policy's time grows with N (for skipping sizes over the budget): the auction of
# LSAP and CAPT is about cubic, the others about linear above the cell list's threshold.
GROWTH = {"gnn": 1.3, "hop1": 1.3, "lsap": 3.0, "capt": 3.0}


def _timed(fn, *args, repeats: int = 1) -> tuple[float, float, object]:
    """(median wall seconds, median CPU seconds of this process, last output) of `repeats`
    calls. On a shared machine the CPU time is the work done; the wall time also counts
    the waiting for the cores."""
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(fn(*args))
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return float(np.median(wall)), float(np.median(cpu)), out


def _policy(name: str, world: WorldParams):
    return trained.load_policy(SHIPPED) if name == "gnn" else policies.baseline(name, world)


def bench_policy(name: str, n: int, steps: int, repeats: int) -> dict:
    world = WorldParams(n_agents=n, horizon=steps)
    policy = _policy(name, world)
    state = jax.jit(lambda k: reset(k, world))(jax.random.PRNGKey(0))
    init = jax.jit(lambda s: policy.init(s, sense(s, world))).lower(state).compile()
    init_s, init_cpu, carry = _timed(init, state, repeats=repeats)
    run = jax.jit(lambda k, s, c: _rollout_from(policy, c, k, s, world))
    start = time.perf_counter()
    compiled = run.lower(jax.random.PRNGKey(1), state, carry).compile()
    compile_s = time.perf_counter() - start
    run_s, run_cpu, coverage = _timed(
        compiled, jax.random.PRNGKey(1), state, carry, repeats=repeats
    )
    memory = compiled.memory_analysis()
    peak = memory.argument_size_in_bytes + memory.output_size_in_bytes + memory.temp_size_in_bytes
    return {
        "policy": name,
        "n_agents": n,
        "step_ms": 1e3 * run_s / steps,
        "step_cpu_ms": 1e3 * run_cpu / steps,
        "init_ms": 1e3 * init_s,
        "init_cpu_ms": 1e3 * init_cpu,
        "peak_mb": peak / 1e6,
        "compile_s": compile_s,
        "final_coverage": float(coverage[-1]),
        "run_seconds": repeats * (run_s + init_s),
    }


def _rollout_from(policy, carry, key, state, world):
    """`world.horizon` steps of the policy from `state` and its `carry` (its init done),
    scored every step as evaluation does; c(t) of the steps."""

    def record(memory, state, action, extras, next_state):
        return memory, rollout.scores(next_state, world)["coverage"]

    started = policies.Policy(lambda state, sensing: carry, policy.act)
    _, coverage = rollout.unroll(started, state, key, world, world.horizon, record)
    return coverage


def bench_neighbors(n: int, repeats: int) -> dict:
    """Sensing and scores of one step (the world's part of a step) on both searches."""
    world = WorldParams(n_agents=n)
    states = jax.jit(jax.vmap(lambda k: reset(k, world)))(
        jax.random.split(jax.random.PRNGKey(0), 4)
    )
    out = {"n_agents": n}
    threshold = neighbors.CELL_LIST_MIN_N
    for label, minimum in (("all_pairs_ms", 10**9), ("cell_list_ms", 0)):
        neighbors.CELL_LIST_MIN_N = minimum  # read when tracing: one compile each
        try:
            fn = jax.jit(jax.vmap(lambda s: (sense(s, world), rollout.scores(s, world))))
            fn = fn.lower(states).compile()
        finally:
            neighbors.CELL_LIST_MIN_N = threshold
        seconds, cpu, _ = _timed(fn, states, repeats=repeats)
        out[label] = 1e3 * seconds / 4
        out[label.replace("_ms", "_cpu_ms")] = 1e3 * cpu / 4
    return out


def bench_sampling(n: int, repeats: int, all_pairs_max_n: int = 2000) -> dict:
    """`world.reset` of one simulation (robots and goals, separated) with the sampler the
    world uses at n, and with the all-pairs one where n <= all_pairs_max_n."""
    world = WorldParams(n_agents=n)
    key = jax.random.PRNGKey(0)
    out = {"n_agents": n}
    threshold = neighbors.CELL_LIST_MIN_N
    for label, minimum in (("all_pairs", 10**9), ("used", threshold)):
        if label == "all_pairs" and n > all_pairs_max_n:
            continue
        neighbors.CELL_LIST_MIN_N = minimum  # read when tracing: one compile each
        try:
            fn = jax.jit(lambda k: reset(k, world)).lower(key).compile()
        finally:
            neighbors.CELL_LIST_MIN_N = threshold
        seconds, cpu, _ = _timed(fn, key, repeats=repeats)
        out[f"reset_{label}_ms"], out[f"reset_{label}_cpu_ms"] = 1e3 * seconds, 1e3 * cpu
    return out


def bench_knn(n: int, repeats: int, k: int = 3) -> dict:
    """The two kNN calls of a step on the cell list (robots -> robots, robots -> goals) at
    uniform points of density 1, and how many rows went to the middle pass and to the
    all-points fallback of `neighbors.k_nearest_passes`."""
    rng = np.random.default_rng(0)
    robots, goals = (jnp.asarray(rng.uniform(0, np.sqrt(n), (n, 2)), jnp.float32) for _ in "rg")

    def both(robots, goals):
        out = []
        for points, exclude_self in ((robots, True), (goals, False)):
            cover = points if exclude_self else jnp.concatenate([points, robots])
            grid = neighbors.build_grid(points, cover)
            out.append(neighbors.k_nearest_passes(points, robots, k, exclude_self, grid))
        return out

    fn = jax.jit(both).lower(robots, goals).compile()
    seconds, cpu, out = _timed(fn, robots, goals, repeats=repeats)
    return {
        "n_agents": n,
        "knn_ms": 1e3 * seconds,
        "knn_cpu_ms": 1e3 * cpu,
        "middle_rows": sum(int(middle.sum()) for _, middle, _ in out),
        "fallback_rows": sum(int(fallback.sum()) for _, _, fallback in out),
    }


def fit_exponent(rows: list[dict], key: str, low: int, high: int) -> float | None:
    """Least-squares k of value ∝ N^k over the rows with low <= N <= high (None: < 2)."""
    points = [(r["n_agents"], r[key]) for r in rows if low <= r["n_agents"] <= high and r[key] > 0]
    if len(points) < 2:
        return None
    x, y = np.log([p[0] for p in points]), np.log([p[1] for p in points])
    return float(np.polyfit(x, y, 1)[0])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max_n", type=int, default=10000)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--budget", type=float, default=150.0)
    parser.add_argument("--policies", default="gnn,hop1,lsap,capt")
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)), help="N of the policies")
    parser.add_argument("--knn_sizes", default="10000,100000", help="N of the kNN table")
    parser.add_argument("--out", default="benchmarks/results/scaling.json")
    args = parser.parse_args()
    sizes = [n for n in map(int, args.sizes.split(",")) if n <= args.max_n]
    started = time.perf_counter()

    search = []
    print(
        "| N | all-pairs (ms / step) | cell list (ms / step) | all-pairs (CPU ms) | "
        "cell list (CPU ms) |\n|---|---|---|---|---|",
        flush=True,
    )
    for n in [n for n in SIZES if n <= min(2000, args.max_n)]:
        search.append(bench_neighbors(n, 2 * args.repeats + 1))
        row = search[-1]
        print(
            f"| {n} | {row['all_pairs_ms']:.2f} | {row['cell_list_ms']:.2f} | "
            f"{row['all_pairs_cpu_ms']:.2f} | {row['cell_list_cpu_ms']:.2f} |",
            flush=True,
        )

    knn = []
    print(
        "\n| N | kNN of a step (ms) | CPU ms | rows to the 5 × 5 pass | rows to all points |"
        "\n|---|---|---|---|---|",
        flush=True,
    )
    for n in map(int, args.knn_sizes.split(",")):
        knn.append(bench_knn(n, args.repeats))
        row = knn[-1]
        print(
            f"| {n} | {row['knn_ms']:.1f} | {row['knn_cpu_ms']:.1f} | {row['middle_rows']} | "
            f"{row['fallback_rows']} |",
            flush=True,
        )

    sampling = []
    print(
        "\n| N | reset, all-pairs sampler (ms) | reset, sampler used (ms) | all-pairs (CPU ms) "
        "| used (CPU ms) |\n|---|---|---|---|---|",
        flush=True,
    )
    for n in sizes:
        sampling.append(bench_sampling(n, args.repeats))
        row = sampling[-1]
        cells = [row.get(f"reset_{m}{u}_ms") for u in ("", "_cpu") for m in ("all_pairs", "used")]
        print(f"| {n} | " + " | ".join("—" if c is None else f"{c:.1f}" for c in cells) + " |")

    rows = []
    print(
        "\n| policy | N | ms / step | CPU ms / step | init (ms) | init (CPU ms) | peak MB | "
        "compile (s) | c(T) |\n|---|---|---|---|---|---|---|---|---|",
        flush=True,
    )
    for name in args.policies.split(","):
        last = None
        for n in sizes:
            growth = (n / last["n_agents"]) ** GROWTH[name] if last else 0
            if last and last["run_seconds"] * growth > args.budget:
                print(f"| {name} | {n} | skipped (predicted over the {args.budget:g} s budget) |")
                break
            last = bench_policy(name, n, args.steps, args.repeats)
            rows.append(last)
            print(
                f"| {name} | {n} | {last['step_ms']:.2f} | {last['step_cpu_ms']:.2f} | "
                f"{last['init_ms']:.1f} | {last['init_cpu_ms']:.1f} | "
                f"{last['peak_mb']:.1f} | {last['compile_s']:.1f} | "
                f"{last['final_coverage']:.3f} |",
                flush=True,
            )

    exponents = {}
    fmt = lambda v: "—" if v is None else f"{v:.2f}"  # noqa: E731
    print(
        "\n| policy | k, wall (N = 100 … max) | k, wall (1000 … 10000) | k, CPU (1000 … 10000) "
        "| k of init, CPU (1000 … 10000) |\n|---|---|---|---|---|"
    )
    for name in args.policies.split(","):
        mine = [r for r in rows if r["policy"] == name]
        exponents[name] = {
            "all": fit_exponent(mine, "step_ms", 100, 10**9),
            "large": fit_exponent(mine, "step_ms", 1000, 10000),
            "large_cpu": fit_exponent(mine, "step_cpu_ms", 1000, 10000),
            "init_large_cpu": fit_exponent(mine, "init_cpu_ms", 1000, 10000),
        }
        print(f"| {name} | " + " | ".join(fmt(v) for v in exponents[name].values()) + " |")
    sampler_k = fit_exponent(sampling, "reset_used_cpu_ms", 1000, 10000)
    print(f"\nsampler (reset), k of CPU time (1000 … 10000): {fmt(sampler_k)}")
    results = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
            "device": str(jax.devices()[0]),
        },
        "settings": vars(args),
        "cell_list_min_n": neighbors.CELL_LIST_MIN_N,
        "neighbor_search": search,
        "knn": knn,
        "sampling": sampling,
        "sampling_exponent_cpu": sampler_k,
        "rows": rows,
        "exponents": exponents,
        "seconds": time.perf_counter() - started,
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(results, f, indent=2)
    print(f"\nwrote {args.out} ({results['seconds']:.0f} s)")


if __name__ == "__main__":
    main()

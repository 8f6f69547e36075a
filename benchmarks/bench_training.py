"""Where the training time goes: one epoch of each training config, part by part.

    python benchmarks/bench_training.py [--configs quick,cpu,edge,paper] [--cores N]
                                        [--out FILE.json]

For each config (`configs/il_rl.py:<variant>`; `paper` is the default variant) and each
of its stages, the parts of one epoch are timed apart, compile excluded (median of the
repeats): the IL stage's collection (its trajectories driven by the GNN, the expert
relabelling every state; "GNN + world" is the same rollouts without the expert, the
expert's share is the difference), its updates, and the held-out evaluation; the APG
stage's windows (forward and backward through the world); the TD3 stage's collection and
updates. Parts too slow to run whole are timed on a slice (a group of trajectories, a few
updates) and scaled to the epoch, which the table says. The achieved GFLOP/s of an update
(XLA's own flop count of the compiled step over its time) is set against a float32 matmul
peak: each timed call (five, or two of a slow part) between two peaks, read against the
higher of the two, and the table gives the median share and its range. On a shared
machine the cores' speed drifts within a run, and a peak measured once at the start can
be far from the one the update met. `--cores 1` runs on one core (the first of this process's),
as the shipped policies were trained.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from umpjax.configs import il_rl
from umpjax.learning import buffer
from umpjax.learning.apg import learner as apg
from umpjax.learning.apg.params import APGParams
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.imitation import learner as imitation
from umpjax.learning.td3 import learner as td3
from umpjax.policies.policies import learned
from umpjax.policies.rollout import evaluate_actor, rollout_batch
from umpjax.sim.world import reset
from umpjax.training import world_from_config


def timed(fn, *args, repeats: int = 2) -> tuple[float, float]:
    """(median seconds of a call, compile seconds) of a jitted `fn` on `args`."""
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    seconds = float(np.median(times))
    return seconds, max(0.0, first - seconds)


def flops(fn, *args) -> float:
    """XLA's flop count of the compiled `fn` on `args`."""
    analysis = fn.lower(*args).compile().cost_analysis()
    analysis = analysis[0] if isinstance(analysis, (list, tuple)) else analysis
    return float(analysis.get("flops", float("nan")))


_SQUARE = jax.jit(lambda a: a @ a)


def matmul_peak(size: int = 2048) -> float:
    """GFLOP/s of a float32 (size × size) matmul, best of five."""
    a = jax.random.normal(jax.random.PRNGKey(0), (size, size), jnp.float32)
    jax.block_until_ready(_SQUARE(a))
    best = min(timed(_SQUARE, a, repeats=1)[0] for _ in range(5))
    return 2 * size**3 / best / 1e9


def timed_beside_peak(fn, *args, pairs: int = 5, budget_s: float = 10.0):
    """Calls of a jitted `fn(*args)`, each between two matmul peaks: (median seconds of a
    call, compile seconds, [(seconds, peak)] of each call with the higher of its two
    peaks). `pairs` calls, or 2 once the calls have taken `budget_s`. On a shared machine
    the cores' speed drifts within a run: each call is read against its own moment's peak,
    and the spread of the shares says how far one reading is to be trusted."""
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - start
    peaks, samples = [matmul_peak()], []
    while len(samples) < pairs and (len(samples) < 2 or sum(s for s, _ in samples) < budget_s):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        seconds = time.perf_counter() - start
        peaks.append(matmul_peak())
        samples.append((seconds, max(peaks[-2:])))
    seconds = float(np.median([s for s, _ in samples]))
    return seconds, max(0.0, first - seconds), samples


def part(name, seconds, scale, compile_s, work=None, flop=None, samples=None):
    row = {
        "part": name,
        "seconds_per_epoch": seconds * scale,
        "measured_seconds": seconds,
        "scaled_by": scale,
        "compile_seconds": compile_s,
    }
    if work is not None:
        row["robot_samples_per_s"] = work / seconds
    if flop is not None:
        shares = [flop / s / 1e9 / peak for s, peak in samples]
        row["gflops_per_s"] = flop / seconds / 1e9
        row["matmul_peak_gflops"] = float(np.median([peak for _, peak in samples]))
        row["share_of_peak"] = float(np.median(shares))  # each call against its own peak
        row["share_range"] = [min(shares), max(shares)]
        row["calls"] = len(samples)
    return row


def share_cell(row) -> str:
    """`47%, 41–53% of 5 calls`: the median share of the peak and its range."""
    low, high = row["share_range"]
    return (
        f"{100 * row['share_of_peak']:.0f}%, {100 * low:.0f}–{100 * high:.0f}% "
        f"of {row['calls']} calls"
    )


def bench_il(config, world, learner, max_group: int, max_updates: int):
    il = config.il
    group = min(il.trajectories, max_group)
    key = jax.random.PRNGKey(1)
    state = learner.init(jax.random.PRNGKey(0))
    actor_params = state.actor.params
    collect = jax.jit(
        lambda p, k: imitation.collect(
            learner.actor, p, k, 0.0, world, group, config.expert_warm_eps_start, il.action_noise
        )
    )
    policy_only = jax.jit(
        lambda p, k: (
            rollout_batch(
                learned(learner.actor.apply, p), jax.random.split(k, group), world
            ).coverage
        )
    )
    collect_s, collect_c = timed(collect, actor_params, key)
    gnn_s, gnn_c = timed(policy_only, actor_params, key)
    scale = il.trajectories / group
    state = state._replace(buffer=buffer.add_batch(state.buffer, collect(actor_params, key)))
    updates = min(il.updates_per_epoch, max_updates)
    keys = jax.random.split(key, updates)
    update_s, update_c, update_samples = timed_beside_peak(
        scanned_updates, learner.update, state, keys
    )
    eval_keys = jax.random.split(key, config.eval_sims)
    evaluate = jax.jit(lambda p: evaluate_actor(learner.actor, p, eval_keys, world))
    eval_s, eval_c = timed(evaluate, actor_params)
    robot_samples = updates * il.batch_size * world.n_agents
    return [
        part("IL collection: GNN + world", gnn_s, scale, gnn_c),
        part("IL collection: expert (LSAP) relabel", collect_s - gnn_s, scale, collect_c),
        part(
            "IL updates",
            update_s,
            il.updates_per_epoch / updates,
            update_c,
            robot_samples,
            flops(jax.jit(learner.update), state, key) * updates,
            update_samples,
        ),
        part("IL evaluation", eval_s, 1.0, eval_c),
    ]


@functools.partial(jax.jit, static_argnums=0)
def scanned_updates(update, state, keys):
    """`len(keys)` updates of a learner's `update` (stages.Learner), one scan."""
    return jax.lax.scan(update, state, keys)[0]


def bench_apg(config, world, actor_params):
    learner = apg.make_apg(TrainingParams.from_config(config))
    a = APGParams.from_config(config.apg)
    states = jax.vmap(lambda k: reset(k, world))(
        jax.random.split(jax.random.PRNGKey(2), a.trajectories)
    )
    window = jax.jit(
        jax.grad(lambda p, s: apg.window_cost(learner.actor, p, s, None, world, a, a.window)[0])
    )
    seconds, compile_s, samples = timed_beside_peak(window, actor_params, states)
    robot_steps = a.trajectories * a.window * world.n_agents
    return [
        part(
            "APG windows (forward + backward)",
            seconds,
            world.horizon // a.window,
            compile_s,
            robot_steps,
            # XLA's cost analysis counts a loop body once; the window's scan runs it
            # `window` times.
            flops(window, actor_params, states) * a.window,
            samples,
        )
    ]


def bench_td3(config, world, actor_params, max_group: int, max_updates: int):
    """TD3's collection (a group of trajectories, scaled) and its updates: a whole number
    of actor periods (the critic every update, the actor and the targets every d-th, d
    the policy delay), on a buffer holding one group's transitions."""
    block = config.td3
    small = config.copy_and_resolve_references()
    small.td3.trajectories = min(block.trajectories, max_group)
    learner = td3.make_td3(TrainingParams.from_config(small))
    warm = config.expert_warm_eps_start
    collect = jax.jit(lambda p, k: td3.collect(learner.actor, p, k, world, small.td3, warm))
    key = jax.random.PRNGKey(3)
    collect_s, collect_c = timed(collect, actor_params, key, repeats=1)
    state = learner.init(jax.random.PRNGKey(4), actor_params)
    state = state._replace(buffer=buffer.add_batch(state.buffer, collect(actor_params, key)))
    delay = block.policy_delay
    updates = max(1, max_updates // delay) * delay
    update_s, update_c, update_samples = timed_beside_peak(
        scanned_updates, learner.update, state, jax.random.split(key, updates)
    )
    # XLA's count of one update at a known step, where its conditional actor update is
    # folded away: without it (the critic alone) and with it.
    counts = [
        flops(
            jax.jit(
                lambda s, k, at=at: learner.update(
                    s._replace(critic=s.critic.replace(step=jnp.int32(at))), k
                )
            ),
            state,
            key,
        )
        for at in (0, delay - 1)
    ]
    robot_samples = updates * block.batch_size * world.n_agents
    return [
        part(
            "TD3 collection (actor + expert reward)",
            collect_s,
            block.trajectories / small.td3.trajectories,
            collect_c,
        ),
        part(
            "TD3 updates",
            update_s,
            block.updates_per_epoch / updates,
            update_c,
            robot_samples,
            updates * counts[0] + (updates // delay) * (counts[1] - counts[0]),
            update_samples,
        ),
    ]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--configs", default="quick,cpu,edge,paper")
    parser.add_argument("--out", default="benchmarks/results/training.json")
    parser.add_argument(
        "--max_group",
        type=int,
        default=16,
        help="trajectories collected per timed call (scaled to the epoch)",
    )
    parser.add_argument(
        "--max_updates", type=int, default=20, help="updates per timed call (scaled to the epoch)"
    )
    parser.add_argument(
        "--cores",
        type=int,
        default=0,
        help="run on this many of this process's cores (0: all of them); set before JAX starts",
    )
    args = parser.parse_args()
    if args.cores:
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: args.cores])
    cores = len(os.sched_getaffinity(0))
    peak = matmul_peak()
    print(f"float32 matmul peak (2048², {cores} cores): {peak:.1f} GFLOP/s", flush=True)
    results = {}
    for name in args.configs.split(","):
        config = il_rl.get_config("" if name == "paper" else name)
        world = world_from_config(config)
        learner = imitation.make_imitation(TrainingParams.from_config(config))
        actor_params = learner.init(jax.random.PRNGKey(0)).actor.params
        rows = bench_il(config, world, learner, args.max_group, args.max_updates)
        stages = [s.strip() for s in config.stages.split(",")]
        if "apg" in stages:
            rows += bench_apg(config, world, actor_params)
        if "td3" in stages:
            rows += bench_td3(config, world, actor_params, args.max_group, args.max_updates)
        results[name] = {"stages": stages, "n_agents": world.n_agents, "parts": rows}
        for row in rows:
            print(name, row, flush=True)

    lines = [
        "| config | part | s / epoch | timed on | robot-samples / s "
        "| GFLOP/s (% of peak: median, range) |",
        "|---|---|---|---|---|---|",
    ]
    for name, result in results.items():
        for row in result["parts"]:
            rate, gf = row.get("robot_samples_per_s"), row.get("gflops_per_s")
            cells = [
                f"{name} (N={result['n_agents']})",
                row["part"],
                f"{row['seconds_per_epoch']:.2f}",
                "the epoch" if row["scaled_by"] == 1 else f"1/{row['scaled_by']:.3g} of it",
                "-" if rate is None else f"{rate:,.0f}",
                "-" if gf is None else f"{gf:.1f} ({share_cell(row)})",
            ]
            lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    print(
        f"\none epoch, compile excluded, {cores} cores; each timed call against the higher of "
        f"the matmul peaks just before and just after it (at the start: {peak:.1f} GFLOP/s)"
        f"\n{table}"
    )
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    meta = {
        "jax": jax.__version__,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "cores": cores,
        "loadavg_at_end": os.getloadavg(),
        "matmul_peak_gflops": peak,
    }
    with open(args.out, "w") as f:
        json.dump({"meta": meta, "configs": results, "table": table}, f, indent=2)


if __name__ == "__main__":
    main()

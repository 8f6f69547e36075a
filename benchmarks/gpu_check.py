"""The accelerator check: one script that says what an accelerator machine does with umpjax.

    python benchmarks/gpu_check.py [--quick] [--budget_s 420] [--out FILE.json]

Prints, and writes as JSON: the devices (with their memory where the backend reports it);
the cold auction at batch 64 and 512 × n 100 and 500 against `jit(vmap(optax hungarian))`
(ms per problem, `bench_assignment.bench_solver`); LSAP-expert rollout robot-steps/s at
N = 100 and 1000 (`bench_rollout.lsap_trajectories`); one epoch of the paper's IL config
(`configs/il_rl.py`: seconds, compile seconds, peak device memory); one chunk of its TD3
stage, started from the IL actor. Parts run in that order and each is skipped, saying so,
once the budget (default 7 min, so the whole check ends within 8) is spent. `--quick` runs
the same code at toy sizes, on any machine, in well under a minute (its test runs it on
the CPU). No accelerator was available when it was written: its numbers are not in the
README yet.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
from bench_assignment import bench_solver, make_auction, make_hungarian, paper_instances
from bench_training import timed

from bench_rollout import lsap_trajectories
from umpjax.configs import il_rl
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.imitation import learner as imitation
from umpjax.learning.td3 import learner as td3
from umpjax.runtime import devices
from umpjax.sim.world import WorldParams

FULL = {
    "solver": [(64, 100), (512, 100), (64, 500), (512, 500)],  # (batch, n)
    "rollout": [(100, 64), (1000, 8)],  # (N, simulations), T = 200
    "horizon": 200,
}
QUICK = {"solver": [(4, 8)], "rollout": [(8, 2)], "horizon": 8}


def device_list() -> list[dict]:
    out = []
    for d in jax.devices():
        stats = d.memory_stats() or {}
        out.append(
            {
                "id": d.id,
                "platform": d.platform,
                "kind": d.device_kind,
                "process": d.process_index,
                "memory_bytes": stats.get("bytes_limit"),
            }
        )
    return out


def peak_memory() -> int | None:
    """Peak bytes in use on device 0 so far (None where the backend does not say: CPU)."""
    return (jax.devices()[0].memory_stats() or {}).get("peak_bytes_in_use")


def solvers(sizes, budget_s: float) -> list[dict]:
    rows = []
    for batch, n in sizes:
        costs = paper_instances(batch, n)
        row = {"batch": batch, "n": n}
        for name, make in (("auction", make_auction), ("optax_hungarian", make_hungarian)):
            row[name] = bench_solver(make, costs, repeats=3, budget_s=budget_s)
        rows.append(row)
    return rows


def rollouts(sizes, horizon: int) -> list[dict]:
    rows = []
    for n, sims in sizes:
        timings = {}
        lsap_trajectories(WorldParams(n_agents=n, horizon=horizon), sims, timings=timings)
        robot_steps = sims * n * horizon
        rows.append(
            {"n_agents": n, "sims": sims, "horizon": horizon, **timings}
            | {"robot_steps_per_s": robot_steps / timings["run_seconds"]}
        )
    return rows


def training_config(quick: bool):
    """The paper's IL → RL config; with `quick`, the same code paths at toy sizes. The
    batches split over the devices are rounded up to multiples of their count (100
    trajectories do not split over 8 GPUs; the JSON records the numbers run)."""
    config = il_rl.get_config()
    if quick:
        config.world.update(n_agents=6, horizon=8)
        config.network.update(features=8, filter_taps=2, num_layers=1, mlp_layers=1, mlp_features=8)
        for block in (config.il, config.td3):
            block.update(trajectories=2, buffer_size=64, batch_size=4, updates_per_epoch=2)
        config.eval_sims = 2
    for block in (config.il, config.td3):  # rollout_group is 0: the trajectories split
        block.update(
            trajectories=devices.round_up(block.trajectories),
            batch_size=devices.round_up(block.batch_size),
        )
    return config


def training(config) -> dict:
    """One IL epoch and one TD3 chunk (config.epochs_per_chunk epochs) from its actor."""
    params = TrainingParams.from_config(config)
    learner = imitation.make_imitation(params)
    state = learner.init(jax.random.PRNGKey(0))
    il_s, il_compile = timed(lambda s: learner.train_chunk(jax.tree.map(jnp.copy, s), 1), state)
    result = {
        "il_epoch": {
            "seconds": il_s,
            "compile_seconds": il_compile,
            "trajectories": config.il.trajectories,
            "batch_size": config.il.batch_size,
            "updates": config.il.updates_per_epoch,
            "peak_device_bytes": peak_memory(),
        }
    }
    td3_learner = td3.make_td3(params)
    rl_state = td3_learner.init(jax.random.PRNGKey(1), state.policy_params)
    epochs = config.epochs_per_chunk
    rl_s, rl_compile = timed(
        lambda s: td3_learner.train_chunk(jax.tree.map(jnp.copy, s), epochs), rl_state, repeats=1
    )
    result["td3_chunk"] = {
        "seconds": rl_s,
        "compile_seconds": rl_compile,
        "epochs": epochs,
        "trajectories": config.td3.trajectories,
        "batch_size": config.td3.batch_size,
        "updates_per_epoch": config.td3.updates_per_epoch,
        "peak_device_bytes": peak_memory(),
    }
    return result


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="toy sizes (a CPU test)")
    parser.add_argument("--budget_s", type=float, default=420.0)
    parser.add_argument("--out", default="benchmarks/results/gpu_check.json")
    args = parser.parse_args(argv)
    sizes = QUICK if args.quick else FULL
    deadline = time.perf_counter() + args.budget_s
    report = {
        "meta": {
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "platform": platform.platform(),
            "quick": args.quick,
        },
        "devices": device_list(),
    }
    print(json.dumps(report["devices"], indent=1), flush=True)
    parts = {
        "auction_vs_hungarian": lambda: solvers(sizes["solver"], args.budget_s / 8),
        "lsap_rollout": lambda: rollouts(sizes["rollout"], sizes["horizon"]),
        "training": lambda: training(training_config(args.quick)),
    }
    for name, run in parts.items():
        if time.perf_counter() > deadline:
            report[name] = "skipped (budget spent)"
        else:
            start = time.perf_counter()
            report[name] = run()
            print(f"{name} ({time.perf_counter() - start:.1f} s):", flush=True)
        print(json.dumps(report[name], indent=1), flush=True)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)
    print(f"wrote {args.out}", flush=True)
    return report


if __name__ == "__main__":
    main()

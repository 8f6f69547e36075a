"""umpjax's world beside the simulators a practitioner would pick: JaxMARL's MPE
`simple_spread` (JAX) and VMAS's `simple_spread` (PyTorch, CPU), a batch of worlds
stepping with a fixed random action, N robots (and N landmarks) each, the same dt.

    python benchmarks/bench_peers.py [--quick] [--sizes 10,100,1000,10000]
        [--python /path/to/peers-venv/bin/python] [--out benchmarks/results/peers.json]

Each (simulator, N) cell runs in its own process (`--worker`), so that its peak memory is
its own and a peer that cannot be imported, runs out of the memory cap or the time limit
costs one line of the table. The cells of one N run one after the other in the order
umpjax, JaxMARL, VMAS, `--repeats` times round, so that the ratios compare runs made on
the same cores under the same load; the table quotes the median of the rounds. A peer
that fails at some N is not tried at larger N (its largest feasible N is the last that
ran).

The peers are the optional extra `peers` (`pip install -e '.[peers]'` in a venv of their
own: jaxmarl and vmas pull packages the tests do not need); `--python` names the
interpreter that has them (default: this one). Without them the table says so and shows
umpjax alone.

What a step computes (the honest part of the ratio):
- umpjax: single-integrator step with the speed clip (eq. 5), the kNN sensing of the
  policy (k = 3 nearest robots and goals, the observation vector and the graph), c(t)
  and the robot pairs closer than 2R and 4R; all on the cell list from N = 1000
  (O(N) per step), all-pairs below.
- JaxMARL MPE: double-integrator physics with damping, contact forces between every
  pair of entities (agents and landmarks, O((2N)^2)), an observation of every other
  agent and every landmark per agent (O(N^2) floats), the local and global rewards
  (O(N^2)), communication noise; `step_env` is timed (no auto-reset branch).
- VMAS: the same scenario in PyTorch: physics with collision forces over entity pairs,
  per-agent observations and rewards built in Python loops over agents.
umpjax computes neither forces nor an all-to-all observation; the peers compute no kNN
graph and no coverage within a radius. Robots-steps per second are per robot.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir))
SIMULATORS = ("umpjax", "jaxmarl", "vmas")
SIZES = (10, 100, 1000, 10000)
DT = 0.1
# Robots stepped per call, about: batch = max(1, ROBOTS // N).
ROBOTS = 10_000


def batch_of(n: int) -> int:
    return max(1, ROBOTS // n)


# --------------------------------------------------------------------------- the workers


def _rss_kb(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    return 0


def _timed_loop(call, robot_steps_per_call: int, target_s: float) -> dict:
    """Calls `call()` (blocking) until target_s of wall time passed, at least twice;
    robot-steps per second of wall and of this process's CPU time."""
    calls, wall, cpu = 0, 0.0, 0.0
    while calls < 2 or wall < target_s:
        w, c = time.perf_counter(), time.process_time()
        call()
        wall += time.perf_counter() - w
        cpu += time.process_time() - c
        calls += 1
    steps = calls * robot_steps_per_call
    return {
        "calls": calls,
        "wall_s": wall,
        "cpu_s": cpu,
        "robot_steps_per_s": steps / wall,
        "robot_steps_per_cpu_s": steps / cpu,
    }


def _jax_cell(make_body, init_carry, n, batch, steps, target_s):
    """Compiles `steps` steps of `make_body` (a scan body over the carry) and times it."""
    import jax

    def run(carry):
        return jax.lax.scan(lambda c, _: (make_body(c), None), carry, None, length=steps)[0]

    start = time.perf_counter()
    compiled = jax.jit(run).lower(init_carry).compile()
    compile_s = time.perf_counter() - start
    analysis = compiled.memory_analysis()
    xla_bytes = (
        None
        if analysis is None
        else int(
            analysis.temp_size_in_bytes
            + analysis.argument_size_in_bytes
            + analysis.output_size_in_bytes
        )
    )
    carry = jax.block_until_ready(compiled(init_carry))
    state = {"carry": carry}

    def call():
        state["carry"] = jax.block_until_ready(compiled(state["carry"]))

    timing = _timed_loop(call, n * batch * steps, target_s)
    return {"compile_s": compile_s, "xla_bytes": xla_bytes, **timing}


def worker_umpjax(n, batch, steps, target_s):
    import jax
    import jax.numpy as jnp

    from umpjax.policies import rollout
    from umpjax.sim.world import WorldParams, reset, sense, step

    world = WorldParams(n_agents=n, dt=DT, horizon=steps)
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    states = jax.jit(jax.vmap(lambda k: reset(k, world)))(keys)
    action = jax.random.uniform(jax.random.PRNGKey(1), (batch, n, 2), minval=-1.0, maxval=1.0)

    def one(state, a):
        sensing = sense(state, world)
        nxt = step(state, a, world)
        # everything the step computes is consumed, so that XLA keeps all of it
        used = (
            jnp.sum(sensing.observation)
            + jnp.sum(sensing.neighbors + sensing.nearest_goals)
            + sum(rollout.scores(nxt, world).values())
        )
        return nxt, used

    def body(carry):
        states, acc = carry
        states, used = jax.vmap(one)(states, action)
        return states, acc + jnp.sum(used)

    return _jax_cell(body, (states, jnp.float32(0)), n, batch, steps, target_s)


def worker_jaxmarl(n, batch, steps, target_s):
    import jax
    import jax.numpy as jnp
    from jaxmarl.environments.mpe.default_params import CONTINUOUS_ACT
    from jaxmarl.environments.mpe.simple_spread import SimpleSpreadMPE

    env = SimpleSpreadMPE(
        num_agents=n, num_landmarks=n, action_type=CONTINUOUS_ACT, dt=DT, max_steps=10**9
    )
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    _, states = jax.vmap(env.reset)(keys)
    u = jax.random.uniform(jax.random.PRNGKey(1), (n, batch, 5))
    actions = {a: u[i] for i, a in enumerate(env.agents)}

    def body(carry):
        states, acc, key = carry
        key, sub = jax.random.split(key)
        obs, states, rewards, _, _ = jax.vmap(env.step_env)(
            jax.random.split(sub, batch), states, actions
        )
        used = jnp.sum(jnp.stack(list(obs.values()))) + jnp.sum(jnp.stack(list(rewards.values())))
        return states, acc + used, key

    init = (states, jnp.float32(0), jax.random.PRNGKey(2))
    return _jax_cell(body, init, n, batch, steps, target_s)


def worker_vmas(n, batch, steps, target_s):
    import torch
    import vmas

    torch.set_num_threads(len(os.sched_getaffinity(0)))
    start = time.perf_counter()
    env = vmas.make_env(
        "simple_spread",
        num_envs=batch,
        device="cpu",
        continuous_actions=True,
        seed=0,
        n_agents=n,
    )
    env.reset()
    generator = torch.Generator().manual_seed(1)
    actions = [torch.rand((batch, 2), generator=generator) * 2 - 1 for _ in range(env.n_agents)]
    setup_s = time.perf_counter() - start
    acc = torch.zeros(())

    def call():
        nonlocal acc
        with torch.no_grad():
            for _ in range(steps):
                obs, rewards, _, _ = env.step(actions)
                acc = acc + sum(o.sum() for o in obs) + sum(r.sum() for r in rewards)

    call()  # first steps: allocations, caches
    timing = _timed_loop(call, n * batch * steps, target_s)
    return {"compile_s": setup_s, "xla_bytes": None, **timing}


WORKERS = {"umpjax": worker_umpjax, "jaxmarl": worker_jaxmarl, "vmas": worker_vmas}
IMPORTS = {"umpjax": "umpjax.sim.world", "jaxmarl": "jaxmarl", "vmas": "vmas"}


def worker_main(args) -> None:
    import importlib

    before = _rss_kb("VmRSS")
    try:
        importlib.import_module(IMPORTS[args.worker])
    except Exception as error:  # noqa: BLE001 - any import failure is one line
        print(json.dumps({"status": f"cannot import: {type(error).__name__}: {error}"}))
        return
    imported = _rss_kb("VmRSS")
    result = WORKERS[args.worker](args.n, args.batch, args.steps, args.target)
    result.update(
        status="ok",
        rss_after_import_mb=imported / 1024,
        rss_before_import_mb=before / 1024,
        peak_rss_mb=_rss_kb("VmHWM") / 1024,
    )
    print(json.dumps(result))


# --------------------------------------------------------------------------- the driver


def _available_mb() -> float:
    with open("/proc/meminfo") as f:
        fields = dict(line.split(":", 1) for line in f)
    return int(fields["MemAvailable"].split()[0]) / 1024


def run_cell(python, simulator, n, batch, steps, target_s, timeout_s, memory_mb) -> dict:
    """One worker process; killed past timeout_s or above memory_mb of resident memory."""
    command = [python, os.path.abspath(__file__), "--worker", simulator]
    command += ["--n", str(n), "--batch", str(batch), "--steps", str(steps)]
    command += ["--target", str(target_s)]
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    start = time.perf_counter()

    def first_kill():  # the kernel's OOM killer takes a worker before anything else
        with open("/proc/self/oom_score_adj", "w") as f:
            f.write("1000")

    process = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        preexec_fn=first_kill,
    )
    peak, status = 0.0, None
    while process.poll() is None:
        try:
            with open(f"/proc/{process.pid}/status") as f:
                rss = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
            peak = max(peak, rss / 1024)
        except (OSError, StopIteration):
            pass
        if peak > memory_mb:
            status = f"killed: over the memory cap ({memory_mb:.0f} MB resident)"
        elif time.perf_counter() - start > timeout_s:
            status = f"killed: over the time limit ({timeout_s:.0f} s)"
        if status:
            process.kill()
            process.wait()
            return {"status": status, "seconds": time.perf_counter() - start}
        time.sleep(0.1)
    out, err = process.communicate()
    lines = [line for line in out.splitlines() if line.startswith("{")]
    if process.returncode != 0 or not lines:
        tail = (err.strip().splitlines() or ["no output"])[-1][:200]
        return {"status": f"failed (exit {process.returncode}): {tail}"}
    result = json.loads(lines[-1])
    result["seconds"] = time.perf_counter() - start
    return result


def _median(rounds: list[dict], key: str):
    values = [r[key] for r in rounds if r.get("status") == "ok" and r.get(key) is not None]
    return statistics.median(values) if values else None


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--worker", choices=SIMULATORS, help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--batch", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--steps", type=int, default=20, help="steps per timed call")
    parser.add_argument("--target", type=float, default=3.0, help="seconds of timed calls")
    parser.add_argument("--quick", action="store_true", help="N = 10 and 100, one round")
    parser.add_argument("--sizes", default=",".join(map(str, SIZES)))
    parser.add_argument("--simulators", default=",".join(SIMULATORS))
    parser.add_argument("--repeats", type=int, default=2, help="rounds of each N")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds per cell")
    parser.add_argument(
        "--memory_mb", type=float, default=None, help="cap per cell (default: half of available)"
    )
    parser.add_argument("--python", default=sys.executable, help="interpreter with the peers")
    parser.add_argument("--out", default="benchmarks/results/peers.json")
    args = parser.parse_args()
    if args.worker:
        return worker_main(args)

    sizes = (10, 100) if args.quick else tuple(int(s) for s in args.sizes.split(","))
    repeats = 1 if args.quick else args.repeats
    simulators = args.simulators.split(",")
    memory_mb = args.memory_mb or _available_mb() / 2
    failed: dict[str, str] = {}
    cells = []
    for n in sizes:
        batch = batch_of(n)
        rounds = {s: [] for s in simulators}
        for _ in range(repeats):
            for sim in simulators:
                if sim in failed:
                    continue
                result = run_cell(
                    args.python, sim, n, batch, args.steps, args.target, args.timeout, memory_mb
                )
                rounds[sim].append(result)
                print(n, batch, sim, json.dumps(result), flush=True)
                if result["status"] != "ok":
                    failed[sim] = f"{result['status']} at N={n}"
        row = {"n": n, "batch": batch, "simulators": {}}
        for sim in simulators:
            runs = rounds[sim]
            ok = [r for r in runs if r.get("status") == "ok"]
            row["simulators"][sim] = {
                "status": "ok" if ok else (runs[-1]["status"] if runs else failed.get(sim)),
                "rounds": runs,
                "robot_steps_per_s": _median(runs, "robot_steps_per_s"),
                "robot_steps_per_cpu_s": _median(runs, "robot_steps_per_cpu_s"),
                "peak_rss_mb": _median(runs, "peak_rss_mb"),
                "added_rss_mb": (
                    statistics.median(r["peak_rss_mb"] - r["rss_after_import_mb"] for r in ok)
                    if ok
                    else None
                ),
                "xla_mb": None
                if _median(runs, "xla_bytes") is None
                else _median(runs, "xla_bytes") / 2**20,
                "compile_s": _median(runs, "compile_s"),
            }
        cells.append(row)

    lines = [
        "| N | batch | "
        + " | ".join(f"{s} robot-steps/s (CPU s)" for s in simulators)
        + " | "
        + " | ".join(f"umpjax / {s}" for s in simulators[1:])
        + " | "
        + " | ".join(f"{s} peak RSS MB" for s in simulators)
        + " |",
        "|---|---|" + "---|" * (3 * len(simulators) - 1),
    ]
    for row in cells:
        cols = row["simulators"]

        def rate(sim, cols=cols):
            c = cols[sim]
            if c["robot_steps_per_cpu_s"] is None:
                return str(c["status"])[:60]
            return f"{c['robot_steps_per_s']:.3g} ({c['robot_steps_per_cpu_s']:.3g})"

        def ratio(sim, cols=cols):
            a, b = cols["umpjax"]["robot_steps_per_cpu_s"], cols[sim]["robot_steps_per_cpu_s"]
            return "-" if a is None or b is None else f"{a / b:.3g}×"

        def rss(sim, cols=cols):
            c = cols[sim]
            return "-" if c["peak_rss_mb"] is None else f"{c['peak_rss_mb']:.0f}"

        lines.append(
            f"| {row['n']} | {row['batch']} | "
            + " | ".join(rate(s) for s in simulators)
            + " | "
            + " | ".join(ratio(s) for s in simulators[1:])
            + " | "
            + " | ".join(rss(s) for s in simulators)
            + " |"
        )
    largest = {
        s: max(
            (r["n"] for r in cells if r["simulators"][s]["robot_steps_per_cpu_s"] is not None),
            default=None,
        )
        for s in simulators
    }
    print(
        "\nrobot-steps per second of wall time (and per CPU second of the process), median "
        f"of {repeats} round(s); ratios per CPU second; dt = {DT}; fixed random actions; "
        f"batch = max(1, {ROBOTS} // N) worlds; cores {sorted(os.sched_getaffinity(0))}\n"
        + "\n".join(lines)
    )
    print("largest N that ran: " + ", ".join(f"{s} {largest[s]}" for s in simulators))
    for sim, why in failed.items():
        print(f"{sim}: {why}")

    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    meta = {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "cores": sorted(os.sched_getaffinity(0)),
        "loadavg_at_end": os.getloadavg(),
        "python": args.python,
        "repeats": repeats,
        "steps_per_call": args.steps,
        "target_s": args.target,
        "memory_cap_mb": memory_mb,
        "dt": DT,
    }
    with open(args.out, "w") as f:
        json.dump(
            {"meta": meta, "cells": cells, "largest_n": largest, "table": "\n".join(lines)},
            f,
            indent=2,
        )


if __name__ == "__main__":
    main()

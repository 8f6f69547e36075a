"""Where a compiled program's time goes, op by op: the IL update, or a cold auction.

    python benchmarks/profile_ops.py [--program il|auction] [--config edge] [--updates 20]
                                     [--n 100] [--batch 64] [--cores N] [--out FILE.json]

`il`: `--updates` IL updates of `configs/il_rl.py:<config>` in one scan, as training runs
them, on a buffer of collected states. `auction`: one cold solve of `--batch` paper
instances of size `--n` (benchmarks/bench_assignment.py's), beside SciPy's loop on the
same matrices. The program is timed untraced, then traced once (`jax.profiler`), and the
trace's op times are summed per unit (an update; a bidding round, the runs of the loop
body's most frequent op). The dots are grouped by who runs them, YNNPACK's fusions or
XLA's own dot emitter, each with its flops (2·M·N·K, read from the compiled HLO) and
GFLOP/s; every other op by the module of the network its HLO metadata names (forward or
backward), or by its kind and primitive. Under the profiler the ops run slower than
untraced: read the shares.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import tempfile
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np
from bench_assignment import paper_instances
from bench_training import matmul_peak, scanned_updates, timed
from scipy.optimize import linear_sum_assignment

from umpjax.configs import il_rl
from umpjax.learning import buffer
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.imitation import learner as imitation
from umpjax.solver.assignment import auction
from umpjax.training import world_from_config

_INSTRUCTION = re.compile(r"\s*(?:ROOT )?%([\w.\-]+) = (\w+)\[([\d,]*)\]")
_COMPUTATION = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$")
_DOT = re.compile(r" dot\(%([\w.\-]+)")
_CONTRACTING = re.compile(r"lhs_contracting_dims=\{([\d,]*)\}")
_OP_NAME = re.compile(r'op_name="([^"]+)"')
_CALLS = re.compile(r"calls=%([\w.\-]+)")


def _dims(text: str) -> list[int]:
    return [int(d) for d in text.split(",") if d]


def hlo_ops(text: str) -> dict[str, dict]:
    """Every instruction of a compiled module's text that runs as an op (those inside a
    fusion run as the fusion): its op name (metadata, the jit and scan prefix dropped) and,
    for a dot or a fusion holding dots, its flops."""
    computations, shapes, current = {}, {}, None
    for line in text.splitlines():
        if not line.startswith(" "):
            match = _COMPUTATION.match(line)
            current = match.group(1) if match else None
            computations[current] = []
        elif current is not None:
            computations[current].append(line)
            match = _INSTRUCTION.match(line)
            if match:
                shapes[match.group(1)] = _dims(match.group(3))

    def dot_flops(line: str) -> int:
        out = shapes[_INSTRUCTION.match(line).group(1)]
        lhs = shapes[_DOT.search(line).group(1)]
        contracted = _dims(_CONTRACTING.search(line).group(1))
        return 2 * int(np.prod(out)) * int(np.prod([lhs[d] for d in contracted]))

    fused = {
        _CALLS.search(line).group(1)
        for lines in computations.values()
        for line in lines
        if "fusion(" in line and _CALLS.search(line)
    }
    ops = {}
    for computation, lines in computations.items():
        if computation in fused:  # its instructions run inside their fusion's op
            continue
        for line in lines:
            match = _INSTRUCTION.match(line)
            if not match:
                continue
            name_match = _OP_NAME.search(line)
            op_name = name_match.group(1) if name_match else ""
            op_name = re.sub(r"^jit\([^)]*\)/while/body/(closed_call/)?", "", op_name)
            flops = 0
            if _DOT.search(line):
                flops = dot_flops(line)
            elif "fusion(" in line and _CALLS.search(line):
                body = computations.get(_CALLS.search(line).group(1), [])
                flops = sum(dot_flops(inner) for inner in body if _DOT.search(inner))
            ops[match.group(1)] = {"op_name": op_name, "flops": flops}
    return ops


def group_of(name: str, op: dict) -> str:
    """The row an op's time goes to: its dot kind, else its network module and direction,
    else its kind (the instruction's name) and its primitive."""
    if op["flops"]:
        return "dots: YNNPACK (fused)" if name.startswith("ynn_fusion") else "dots: XLA's emitter"
    parts = op["op_name"].split("/")
    module = [p for p in parts[1:-1] if not p.startswith("jit(")]
    if "Actor" in parts[0] and module:
        direction = "backward" if parts[0].startswith("transpose(") else "forward"
        return f"{direction}: " + re.sub(r"_\d+", "_#", "/".join(module))
    kind = re.sub(r"[.]\d+$", "", name)
    primitive = op["op_name"].rpartition("while/body/")[2]
    return f"{kind} ({re.sub(r'_[0-9]+', '_#', primitive)})" if primitive else kind


def trace_ops(fn, *args) -> tuple[dict[str, float], dict[str, int]]:
    """(microseconds, runs) of each traced op over one call of `fn(*args)`, compiled
    already."""
    with tempfile.TemporaryDirectory() as logdir:
        with jax.profiler.trace(logdir):
            jax.block_until_ready(fn(*args))
        (path,) = glob.glob(os.path.join(logdir, "**", "*.trace.json.gz"), recursive=True)
        with gzip.open(path) as f:
            events = json.load(f)["traceEvents"]
    durations, runs = collections.Counter(), collections.Counter()
    for event in events:
        if event.get("ph") == "X":
            durations[event["name"]] += event["dur"]
            runs[event["name"]] += 1
    return durations, runs


class Program(NamedTuple):
    """A program to profile: the jitted `fn(*args)`, `units(runs)` (how many units one
    call holds, from the trace's op runs), their name, and a line of context."""

    fn: Callable
    args: tuple
    units: Callable[[dict[str, int]], int]
    unit: str
    context: str


def il_program(config_name: str, updates: int) -> Program:
    """`updates` IL updates of `configs/il_rl.py:<config_name>`, one scan."""
    config = il_rl.get_config("" if config_name == "paper" else config_name)
    world = world_from_config(config)
    learner = imitation.make_imitation(TrainingParams.from_config(config))
    state = learner.init(jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    group = min(config.il.trajectories, 16)
    collect = jax.jit(
        lambda p, k: imitation.collect(
            learner.actor, p, k, 0.0, world, group, config.expert_warm_eps_start
        )
    )
    state = state._replace(buffer=buffer.add_batch(state.buffer, collect(state.actor.params, key)))
    keys = jax.random.split(key, updates)
    return Program(
        scanned_updates, (learner.update, state, keys), lambda runs: updates, "update", config_name
    )


def auction_program(n: int, batch: int) -> Program:
    """A cold auction of `batch` paper instances of size `n`, beside SciPy's loop."""
    costs = paper_instances(batch, n)
    start = time.perf_counter()
    for cost in costs:
        linear_sum_assignment(cost)
    scipy_ms = (time.perf_counter() - start) / batch * 1e3
    return Program(
        jax.jit(lambda c: auction(c)),
        (jax.device_put(costs),),
        lambda runs: max(runs.values()),  # the loop body's most frequent op: once a round
        "bidding round",
        f"cold auction, n = {n}, batch {batch} (SciPy's loop: {scipy_ms:.3f} ms a problem)",
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--program", choices=("il", "auction"), default="il")
    parser.add_argument("--config", default="edge", help="il: configs/il_rl.py's variant")
    parser.add_argument("--updates", type=int, default=20, help="il: updates in the scan")
    parser.add_argument("--n", type=int, default=100, help="auction: problem size")
    parser.add_argument("--batch", type=int, default=64, help="auction: problems")
    parser.add_argument("--cores", type=int, default=0, help="0: all of this process's")
    parser.add_argument("--out", help="default: benchmarks/results/profile_<program>.json")
    args = parser.parse_args()
    for flag in ("updates", "n", "batch"):
        if getattr(args, flag) < 1:
            parser.error(f"--{flag}={getattr(args, flag)}: must be >= 1")
    if args.cores:
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: args.cores])
    if args.program == "il":
        program = il_program(args.config, args.updates)
    else:
        program = auction_program(args.n, args.batch)

    ops = hlo_ops(program.fn.lower(*program.args).compile().as_text())
    seconds, _ = timed(program.fn, *program.args, repeats=3)
    peak = matmul_peak()
    durations, runs = trace_ops(program.fn, *program.args)
    runs = {name: count for name, count in runs.items() if name in ops}
    units = program.units(runs)
    rows = collections.defaultdict(lambda: {"count": 0.0, "us": 0.0, "flops": 0.0})
    for name, count in runs.items():
        row = rows[group_of(name, ops[name])]
        row["count"] += count / units
        row["us"] += durations[name] / units
        row["flops"] += ops[name]["flops"] * count / units
    op_us = sum(row["us"] for row in rows.values())
    flops = sum(row["flops"] for row in rows.values())
    untraced_us = seconds / units * 1e6
    cores = len(os.sched_getaffinity(0))
    dots = (
        f", {flops / 1e9:.3f} GFLOP of dots: {flops / untraced_us / 1e3:.1f} GFLOP/s, "
        f"{100 * flops / untraced_us / 1e3 / peak:.0f} % of the matmul peak after it"
        if flops
        else ", no dots; the matmul peak after it"
    )
    lines = [
        f"{program.context}: {units} {program.unit}s a call; one {program.unit} untraced "
        f"{untraced_us:.2f} µs{dots} ({peak:.1f} GFLOP/s, {cores} cores); traced, its ops "
        f"{op_us:.2f} µs",
        "",
        f"| ops | per {program.unit} | µs / {program.unit} (traced) | share | GFLOP/s |",
        "|---|---|---|---|---|",
    ]
    ranked = sorted(rows.items(), key=lambda item: -item[1]["us"])
    for group, row in ranked:
        if row["us"] < 0.005 * op_us:
            continue
        rate = f"{row['flops'] / row['us'] / 1e3:.1f}" if row["flops"] else "-"
        lines.append(
            f"| {group} | {row['count']:.2g} | {row['us']:.2f} | "
            f"{100 * row['us'] / op_us:.1f} % | {rate} |"
        )
    small = sum(row["us"] for row in rows.values() if row["us"] < 0.005 * op_us)
    lines.append(f"| the rest (each under 0.5 %) | | {small:.2f} | {100 * small / op_us:.1f} % | |")
    table = "\n".join(lines)
    print(table)
    out = args.out or f"benchmarks/results/profile_{args.program}.json"
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    with open(out, "w") as f:
        json.dump(
            {
                "program": vars(args),
                "context": program.context,
                "cores": cores,
                "units_per_call": units,
                "unit_seconds": seconds / units,
                "dot_flops_per_unit": flops,
                "matmul_peak_gflops": peak,
                "groups": dict(ranked),
                "table": table,
            },
            f,
            indent=2,
        )


if __name__ == "__main__":
    main()

"""Where the IL update's time goes, op by op: a trace of the compiled updates.

    python benchmarks/profile_il.py [--config edge] [--updates 20] [--cores N]
                                    [--out FILE.json]

Compiles `--updates` IL updates of `configs/il_rl.py:<config>` in one scan, as training
runs them, on a buffer of collected states; times the call untraced, then traces it once
(`jax.profiler`) and sums the trace's op times per update. The dots are grouped by who
runs them, YNNPACK's fusions or XLA's own dot emitter, each with its flops (2·M·N·K, read
from the compiled HLO) and GFLOP/s; every other op by the module of the network its HLO
metadata names (forward or backward), or by its primitive outside the network (AdamW's
ops, the sampling of the batch, the observation). Under the profiler the ops run slower
than untraced: read the shares.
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

import jax
import numpy as np
from bench_training import matmul_peak, scanned_updates, timed

from configs import il_rl
from umpjax.learning import buffer, imitation
from umpjax.learning.hparams import TrainingParams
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
    else its primitive."""
    if op["flops"]:
        return "dots: YNNPACK (fused)" if name.startswith("ynn_fusion") else "dots: XLA's emitter"
    parts = op["op_name"].split("/")
    module = [p for p in parts[1:-1] if not p.startswith("jit(")]
    if "Actor" in parts[0] and module:
        direction = "backward" if parts[0].startswith("transpose(") else "forward"
        return f"{direction}: " + re.sub(r"_\d+", "_#", "/".join(module))
    label = op["op_name"] or re.sub(r"[.]\d+$", "", name)
    return "outside the network: " + re.sub(r"_\d+", "_#", label)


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


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="edge")
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--cores", type=int, default=0, help="0: all of this process's")
    parser.add_argument("--out", default="benchmarks/results/profile_il.json")
    args = parser.parse_args()
    if args.updates < 1:
        parser.error(f"--updates={args.updates}: must be >= 1")
    if args.cores:
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: args.cores])
    config = il_rl.get_config("" if args.config == "paper" else args.config)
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
    keys = jax.random.split(key, args.updates)

    ops = hlo_ops(scanned_updates.lower(learner.update, state, keys).compile().as_text())
    seconds, _ = timed(scanned_updates, learner.update, state, keys, repeats=3)
    peak = matmul_peak()
    durations, runs = trace_ops(scanned_updates, learner.update, state, keys)
    rows = collections.defaultdict(lambda: {"count": 0.0, "us": 0.0, "flops": 0.0})
    for name, us in durations.items():
        if name in ops:
            row = rows[group_of(name, ops[name])]
            row["count"] += runs[name] / args.updates
            row["us"] += us / args.updates
            row["flops"] += ops[name]["flops"] * runs[name] / args.updates
    op_us = sum(row["us"] for row in rows.values())
    flops = sum(row["flops"] for row in rows.values())
    cores = len(os.sched_getaffinity(0))
    lines = [
        f"{args.config}: one IL update untraced {seconds / args.updates * 1e3:.2f} ms, "
        f"{flops / 1e9:.3f} GFLOP of dots: {flops / (seconds / args.updates) / 1e9:.1f} "
        f"GFLOP/s, {100 * flops / (seconds / args.updates) / 1e9 / peak:.0f} % of the matmul "
        f"peak after it ({peak:.1f} GFLOP/s, {cores} cores); traced, its ops "
        f"{op_us / 1e3:.2f} ms",
        "",
        "| ops | per update | ms / update (traced) | share | GFLOP/s |",
        "|---|---|---|---|---|",
    ]
    ranked = sorted(rows.items(), key=lambda item: -item[1]["us"])
    for group, row in ranked:
        if row["us"] < 0.005 * op_us:
            continue
        rate = f"{row['flops'] / row['us'] / 1e3:.1f}" if row["flops"] else "-"
        lines.append(
            f"| {group} | {row['count']:.0f} | {row['us'] / 1e3:.3f} | "
            f"{100 * row['us'] / op_us:.1f} % | {rate} |"
        )
    small = sum(row["us"] for row in rows.values() if row["us"] < 0.005 * op_us)
    lines.append(
        f"| the rest (each under 0.5 %) | | {small / 1e3:.3f} | {100 * small / op_us:.1f} % | |"
    )
    table = "\n".join(lines)
    print(table)
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(
            {
                "config": args.config,
                "cores": cores,
                "update_seconds": seconds / args.updates,
                "dot_flops": flops,
                "matmul_peak_gflops": peak,
                "groups": dict(ranked),
                "table": table,
            },
            f,
            indent=2,
        )


if __name__ == "__main__":
    main()

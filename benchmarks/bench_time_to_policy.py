"""Time to a policy: the wall time from `python train.py` to the exported policy, cold
compile cache included, and the Table I numbers that policy reaches.

    python benchmarks/bench_time_to_policy.py [--configs fast,wide] [--cores 1,2]
        [--reference exports/wide-seed0] [--num_sims 50] [--train_flags "--config.x=y"]
        [--out benchmarks/results/time_to_policy.json] [--keep DIR]

For each config (a variant of configs/il_rl.py, or a config file FILE[:VARIANT] such as
tests/tiny_configs.py) and each core count, in a fresh temporary directory with an empty
compile cache of its own: `train.py`, `python -m umpjax.export` and Table I of the
exported policy of the last stage against CAPT (`evaluate.py`, N = 100, ρ = 1,
`--num_sims` worlds, paired with CAPT), each a subprocess. One core: the subprocesses
pinned to the first CPU of this process, with one XLA thread
(`--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1`), as
docs/experiments.md trains; N cores: the first N CPUs, XLA's default threads.
`--reference`: an exported workdir, evaluated once on the same worlds, whose policy each
row is paired with (`umpjax.compare`). `--keep DIR`: each row's exported policy, with its
Table I, is kept as DIR/<config>-cores<N> (refused before any work where that exists).

A stage's wall time is the one its exported record keeps (`wall_seconds`: from the
stage's start, compile included, to its last checkpoint, summed over the runs of a resumed
stage; `stage_checkpoints`); the rest of `train.py` (start-up, each stage's final
logging) is in its own column. Robot-samples per second: the robot-steps the stage's
training trajectories simulate (epochs × trajectories × N × T) per wall second of the
stage. A markdown table on stdout, each subprocess's output relayed as it runs, and JSON
at --out.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from typing import NoReturn

import jax

import umpjax.learning  # noqa: F401  (registers the stages that name the policies)
from umpjax import cli, compare
from umpjax.configs import il_rl
from umpjax.reporting import tables
from umpjax.storage import checkpoints, workdirs
from umpjax.training_log import format_duration

ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def fail(message: str) -> NoReturn:
    """Stops with one line naming the bad argument."""
    raise SystemExit(f"bench_time_to_policy.py: {message}")


def config_spec(name: str) -> str:
    """train.py's --config of a `--configs` entry: a variant's name, or FILE[:VARIANT]
    (its file made absolute: the subprocesses run in the repository's root)."""
    if name in il_rl.VARIANTS:
        return f"configs/il_rl.py:{name}"
    path, colon, variant = name.partition(":")
    return os.path.abspath(path) + colon + variant


def kept_path(keep: str, name: str, cores: int) -> str:
    """Where `--keep` puts the exported policy of config `name` on `cores` cores."""
    config = os.path.basename(name).replace(".py", "").replace(":", "-")
    return os.path.join(keep, f"{config}-cores{cores}")


def parse_args(argv=None) -> argparse.Namespace:
    """The arguments, every one checked before any work (`fail`)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--configs",
        default="edge",
        help=f"comma-separated: variants of configs/il_rl.py ({', '.join(il_rl.VARIANTS)}) "
        "or config files FILE[:VARIANT]",
    )
    parser.add_argument("--cores", default="2", help="comma-separated core counts")
    parser.add_argument(
        "--reference", default="", help="an exported workdir whose policy each row is paired with"
    )
    parser.add_argument("--num_sims", type=int, default=50, help="Table I's worlds (paper: 50)")
    parser.add_argument("--train_flags", default="", help="more flags for every train.py")
    parser.add_argument("--out", default="benchmarks/results/time_to_policy.json")
    parser.add_argument(
        "--keep",
        default="",
        help="a folder to keep each row's exported policy in, as <config>-cores<N> with its "
        "Table I in evaluation/table1.json (else deleted with the run)",
    )
    args = parser.parse_args(argv)
    configs, cores = args.configs, args.cores
    args.configs = [name.strip() for name in configs.split(",") if name.strip()]
    if not args.configs:
        fail(f"--configs={configs!r}: name at least one config")
    for name in args.configs:
        if name not in il_rl.VARIANTS and not os.path.isfile(name.split(":", 1)[0]):
            fail(
                f"--configs: {name!r} is neither a variant of configs/il_rl.py "
                f"({', '.join(il_rl.VARIANTS)}) nor a config file"
            )
        try:
            cli.load_config_file(config_spec(name))
        except cli.ConfigFileError as error:
            fail(f"--configs: {error}")
    available = len(os.sched_getaffinity(0))
    try:
        args.cores = [int(count) for count in cores.split(",")]
    except ValueError:
        args.cores = [0]
    if not all(1 <= count <= available for count in args.cores):
        fail(f"--cores={cores!r}: expected core counts from 1 to {available} (this process's CPUs)")
    if args.num_sims < 2:
        fail(f"--num_sims={args.num_sims}: must be >= 2 (a paired interval needs two worlds)")
    if args.reference:
        try:
            args.reference_policy = "gnn_" + checkpoints.latest_stage(args.reference)
        except (OSError, ValueError) as error:
            fail(f"--reference: {error}")
    for name in args.configs if args.keep else ():
        for count in args.cores:
            if os.path.exists(kept_path(args.keep, name, count)):
                fail(f"--keep: {kept_path(args.keep, name, count)} exists; keep into a new name")
    args.train_flags = shlex.split(args.train_flags)
    if not all(flag.startswith("--") for flag in args.train_flags):
        fail(f"--train_flags={shlex.join(args.train_flags)!r}: expected --flag=value ...")
    return args


def environment(cores: int, cache: str) -> tuple[dict, set]:
    """(environment, CPUs) of the subprocesses of a row on `cores` cores, compiling into
    the empty persistent cache `cache`."""
    env = dict(os.environ, UMPJAX_COMPILE_CACHE=cache, PYTHONUNBUFFERED="1")
    if cores == 1:
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} {ONE_THREAD}".strip()
    return env, set(sorted(os.sched_getaffinity(0))[:cores])


def run(label: str, command: list[str], env: dict, cpus: set, log: str) -> float:
    """Runs `command` on `cpus`, its output relayed line by line (prefixed by `label`)
    and kept in `log`; returns its wall seconds. A failure stops the bench, naming the log."""
    start = time.perf_counter()
    with open(log, "w") as kept:
        child = subprocess.Popen(
            command,
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            preexec_fn=lambda: os.sched_setaffinity(0, cpus),
        )
        for line in child.stdout:
            kept.write(line)
            print(f"  {label} | {line.rstrip()}", flush=True)
    if child.wait():
        raise SystemExit(
            f"{label}: {shlex.join(command[1:3])} exited {child.returncode}; see {log}"
        )
    return time.perf_counter() - start


def evaluate(label, checkpoint, policy, num_sims, env, cpus, workdir) -> tuple[dict, dict]:
    """Table I (N = 100, ρ = 1, seed 0) of `policy` of `checkpoint` and of CAPT, paired
    with CAPT: (results, row) of `policy` (`compare.load_row`)."""
    run(
        label,
        [
            sys.executable,
            "evaluate.py",
            "--config=configs/evaluate.py",
            f"--config.policies={policy},capt",
            f"--config.checkpoint={checkpoint}",
            "--config.n_agents=100",
            "--config.density=1",
            f"--config.num_sims={num_sims}",
            "--config.reference=capt",
            "--config.gif=False",
            f"--workdir={workdir}",
        ],
        env,
        cpus,
        workdir + ".log",
    )
    return compare.load_row(os.path.join(workdir, "results.json") + ":" + policy)


def stage_rows(export: str) -> dict:
    """Each exported stage's wall seconds, epochs, runs and robot-samples per second, from
    its record and the config."""
    config = checkpoints.read_config(export)
    world = config.world
    out = {}
    for stage in checkpoints.trained_stages(export):
        path = os.path.join(checkpoints.policy_dir(export, stage), "record.json")
        with open(path) as f:
            record = json.load(f)
        seconds, epochs = record["wall_seconds"], record["epoch"]
        steps = epochs * config[stage].trajectories * world.n_agents * world.horizon
        out[stage] = {
            "wall_seconds": seconds,
            "epochs": epochs,
            "runs": record["runs"],
            "robot_samples_per_s": steps / seconds,
        }
    return out


def paired(entry: dict | None) -> str:
    """'+0.010 [+0.004, +0.016]' of the discounted coverage's paired fields, '—' for none."""
    return "—" if entry is None else tables.format_paired(entry, "discounted_coverage", 3)


def bench_row(name, cores, args, reference, directory) -> dict:
    """Trains, exports and evaluates config `name` on `cores` cores in `directory`."""
    label = f"{name}, {cores} core{'s' if cores > 1 else ''}"
    env, cpus = environment(cores, os.path.join(directory, "compile_cache"))
    workdir, export = os.path.join(directory, "run"), os.path.join(directory, "export")
    print(f"[{label}] train.py in {workdir}, cold compile cache …", flush=True)
    train = [sys.executable, "train.py", f"--config={config_spec(name)}", f"--workdir={workdir}"]
    train_s = run(label, train + args.train_flags, env, cpus, workdir + ".log")
    export_s = run(
        label,
        [sys.executable, "-m", "umpjax.export", f"--workdir={workdir}", f"--out={export}"],
        env,
        cpus,
        export + ".log",
    )
    print(f"[{label}] exported in {format_duration(train_s + export_s)}; Table I …", flush=True)
    policy = "gnn_" + checkpoints.latest_stage(export)
    start = time.perf_counter()
    results, row = evaluate(
        label, export, policy, args.num_sims, env, cpus, os.path.join(directory, "table1")
    )
    vs_reference = None if reference is None else compare.compare((results, row), reference)
    if args.keep:  # the export with its Table I, whole or not at all
        kept = kept_path(args.keep, name, cores)
        shutil.copytree(export, kept + ".partial")
        os.makedirs(os.path.join(kept + ".partial", "evaluation"))
        shutil.copy(
            os.path.join(directory, "table1", "results.json"),
            os.path.join(kept + ".partial", "evaluation", "table1.json"),
        )
        os.replace(kept + ".partial", kept)
    coverage = ("discounted_coverage_paired_diff", "discounted_coverage_paired_ci95")
    return {
        "config": name,
        "cores": cores,
        "cpus": sorted(cpus),
        "policy": policy,
        "stages": stage_rows(export),
        "train_seconds": train_s,
        "export_seconds": export_s,
        "total_seconds": train_s + export_s,
        "evaluate_seconds": time.perf_counter() - start,
        "table1": {
            key: row[key]
            for key in (
                "num_sims",
                "discounted_coverage",
                "final_coverage",
                "collisions",
                *coverage,
            )
        },
        "vs_reference": None if reference is None else {key: vs_reference[key] for key in coverage},
    }


def wall_cell(entry: dict) -> str:
    """'39m02s' (a resumed stage: '39m02s (2 runs)', the sum of its runs)."""
    resumed = f" ({entry['runs']} runs)" if entry["runs"] > 1 else ""
    return format_duration(entry["wall_seconds"]) + resumed


def table(rows: list[dict]) -> str:
    """The markdown table of the rows."""
    lines = [
        "| config | cores | IL wall | APG/TD3 wall | rest of train.py | export "
        "| total to the exported policy | discounted coverage | c(T) | collisions "
        "| Δ vs CAPT [95 %] | Δ vs the reference [95 %] | robot-samples / s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        stages, t1 = row["stages"], row["table1"]
        later = [s for s in stages if s != "il"]
        cells = [
            row["config"],
            str(row["cores"]),
            wall_cell(stages["il"]) if "il" in stages else "—",
            ", ".join(f"{s} {wall_cell(stages[s])}" for s in later) or "—",
            format_duration(row["train_seconds"] - sum(s["wall_seconds"] for s in stages.values())),
            format_duration(row["export_seconds"]),
            f"**{format_duration(row['total_seconds'])}**",
            f"{t1['discounted_coverage']:.3f}",
            f"{t1['final_coverage']:.3f}",
            f"{t1['collisions']:.2f}",
            paired(t1),
            paired(row["vs_reference"]),
            "; ".join(f"{s} {e['robot_samples_per_s']:,.0f}" for s, e in stages.items()),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    args = parse_args(argv)
    started = time.perf_counter()
    scratch = tempfile.mkdtemp(prefix="time_to_policy-")
    reference = None
    if args.reference:
        print(f"[reference] Table I of {args.reference} ({args.reference_policy}) …", flush=True)
        env, cpus = environment(len(os.sched_getaffinity(0)), os.path.join(scratch, "cache"))
        reference = evaluate(
            "reference",
            os.path.abspath(args.reference),
            args.reference_policy,
            args.num_sims,
            env,
            cpus,
            os.path.join(scratch, "reference"),
        )
    rows = []
    for name in args.configs:
        for cores in args.cores:
            directory = os.path.join(scratch, f"{len(rows)}")
            os.makedirs(directory)
            rows.append(bench_row(name, cores, args, reference, directory))
            shutil.rmtree(directory)
    shutil.rmtree(scratch)
    text = table(rows)
    print(
        f"\nfrom `python train.py` to the exported policy, cold compile cache; a stage's "
        f"wall: its start to its last checkpoint, compile included; Table I: N = 100, "
        f"ρ = 1, {args.num_sims} worlds; robot-samples / s: the robot-steps of a stage's "
        f"training trajectories (epochs × trajectories × N × T) per wall second of the "
        f"stage ({format_duration(time.perf_counter() - started)} in all)\n{text}"
    )
    meta = {
        "jax": jax.__version__,
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "loadavg_at_end": os.getloadavg(),
        "num_sims": args.num_sims,
        "reference": args.reference
        and {"workdir": args.reference, "policy": args.reference_policy},
        "train_flags": args.train_flags,
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    workdirs.write_json_atomic(args.out, {"meta": meta, "rows": rows, "table": text})


if __name__ == "__main__":
    main()

"""Two policies evaluated on the same worlds, paired: each a row of an `evaluate.py`
results.json, named `PATH:POLICY`, from two runs or one.

    python -m umpjax.compare --a=runs/demo/table1/results.json:gnn_apg \
        --b=runs/demo/table1-shipped/results.json:gnn_apg

Prints, for every per-simulation metric, both means and the mean of a − b over the
worlds with its paired bootstrap 95 % interval (`stats.paired_fields`). The rows must
be of the same cell (N, ρ, start layout, communication interval), and the evaluations of
the same seed and world settings, so that simulation i of both starts from the same world.
"""

from __future__ import annotations

import os

from absl import flags

from umpjax import cli
from umpjax.evaluation import results_files
from umpjax.reporting import stats, tables
from umpjax.reporting.grid import AXES, row_key

# The world settings that differ between the cells of one evaluation (a row names its
# own), and what a learned policy observes, which leaves the worlds as they are; every
# other world field must agree for simulation i to be the same world.
_CELL_FIELDS = {*AXES, "goal_sensing"}


def load_row(spec: str) -> tuple[dict, dict]:
    """(results, row) of `PATH:POLICY`; a one-line ValueError naming what is missing."""
    path, sep, policy = spec.rpartition(":")
    if not sep or not path or not policy:
        raise ValueError(f"{spec!r}: expected PATH:POLICY, e.g. runs/x/results.json:gnn_apg")
    if not os.path.isfile(path):
        raise ValueError(f"{path!r}: no such results.json (from evaluate.py --workdir=DIR)")
    results = results_files.read_results(path)  # one line naming the file, row and field
    rows = [r for r in results["rows"] if r["policy"] == policy]
    if len(rows) != 1:
        known = sorted({r["policy"] for r in results["rows"]})
        count = "no row" if not rows else f"{len(rows)} rows (one cell at a time)"
        raise ValueError(f"{path}: {count} of policy {policy!r}; it has {', '.join(known)}")
    if "per_simulation" not in rows[0]:
        raise ValueError(f"{path}: {policy!r} has no per-simulation numbers (evaluate it again)")
    return results, rows[0]


def _world(results: dict) -> dict:
    world = results["config"]["world"]
    return {k: v for k, v in world.items() if k not in _CELL_FIELDS}


def compare(a: tuple[dict, dict], b: tuple[dict, dict]) -> dict:
    """The paired fields of row a against row b (`stats.paired_fields`), each given as
    (results, row); a one-line ValueError where they were not run on the same worlds."""
    (results_a, row_a), (results_b, row_b) = a, b
    if row_a == row_b and results_a["config"] == results_b["config"]:
        raise ValueError(
            f"a and b are the same row ({row_a['policy']}, the same numbers of the same "
            f"evaluation): its paired difference is 0 on every world; compare another "
            f"policy or another run"
        )
    checks = (
        (
            "cell (N, ρ, layout, comm interval)",
            row_key(row_a)[1:],
            row_key(row_b)[1:],
        ),
        ("evaluation seed", results_a["config"]["seed"], results_b["config"]["seed"]),
        ("world settings", _world(results_a), _world(results_b)),
    )
    for what, value_a, value_b in checks:
        if value_a != value_b:
            raise ValueError(f"not the same worlds: {what} {value_a} against {value_b}")
    worlds = min(row_a["num_sims"], row_b["num_sims"])
    if worlds < 2:
        raise ValueError(
            f"paired on {worlds} world: a mean difference's interval needs at least 2 "
            f"simulations on both sides (evaluate with --config.num_sims >= 2)"
        )
    return stats.paired_fields(row_a, row_b, results_a["config"]["seed"])


def lines(a: tuple[dict, dict], b: tuple[dict, dict], label_a: str, label_b: str) -> list[str]:
    """The printed comparison: a header, then one line per metric."""
    paired = compare(a, b)
    row_a, row_b = a[1], b[1]
    out = [
        f"{label_a} − {label_b}, paired on {paired['paired_num_sims']} worlds "
        f"(N = {row_a['n_agents']}, ρ = {row_a['density']:g}):"
    ]
    if row_a["per_simulation"] == row_b["per_simulation"]:
        out.append("  note: both rows hold the same numbers on every world: a − b is 0")
    for metric in stats.paired_metrics():
        digits = 3 if "coverage" in metric else 2
        means = (
            stats.per_world(r, metric)[: paired["paired_num_sims"]].mean() for r in (row_a, row_b)
        )
        mean_a, mean_b = means
        out.append(
            f"  {metric}: {mean_a:.{digits}f} against {mean_b:.{digits}f}, "
            f"a − b {tables.format_paired(paired, metric, digits)}"
        )
    return out


def main() -> None:
    """The command (`python -m umpjax.compare`): defines its flags, then parses and runs."""
    flags.DEFINE_string("a", None, "PATH:POLICY, a results.json and one of its policies.")
    flags.DEFINE_string("b", None, "PATH:POLICY of the same worlds, the reference.")
    flags.mark_flags_as_required(["a", "b"])
    cli.describe(__doc__, ["a", "b"])

    def run(argv):
        del argv
        a, b = load_row(flags.FLAGS.a), load_row(flags.FLAGS.b)
        print("\n".join(lines(a, b, flags.FLAGS.a, flags.FLAGS.b)))

    cli.run(run)


if __name__ == "__main__":
    main()

"""Every table and figure of the paper from one training workdir, and a markdown report.

    python -m umpjax.report --workdir=runs/il_rl [--out=DIR] [--num_sims=50] [--grid_policy=gnn_td3]

Writes under `--out` (default `<workdir>/paper/`; `make paper` uses `runs/paper/<name>`,
so a shipped workdir such as `pretrained/cpu` stays unmodified): `table1/` (Table I, Fig. 3,
animations), `grid/` (Table II, the discounted-coverage grid, Figs. 4–6), `scenarios/`
(every Table I policy in every start layout), `delay/` (the latest stage against the
communication interval), the training curves (Fig. 2) and `report.md` linking them all,
under a summary line: the latest stage against the best baseline after the LSAP expert,
by the paired difference on the same worlds (Table I's differences are to CAPT).
Each evaluation is `umpjax.evaluation.evaluation.evaluate`, the same code as evaluate.py.
"""

from __future__ import annotations

import os
import shutil
import time

from absl import flags, logging

from umpjax import cli, extensions
from umpjax.evaluation import evaluation, plans, results_files
from umpjax.evaluation.params import EvalParams, default_config
from umpjax.learning import trained
from umpjax.policies import policy_names
from umpjax.reporting import stats, tables
from umpjax.sim import layouts
from umpjax.storage import checkpoints, pretrained, workdirs

# The scenarios table has every start layout (`layouts.LAYOUTS`), a sized one with each of
# these sizes that divides N (clusters of C); the delay plot these communication
# intervals (s).
CLUSTER_SIZES = (1, 5, 10, 20, 25)
COMM_INTERVALS = "0,0.1,0.2,0.5,1"


# The reference of Table I's paired differences: the baseline the paper sets its GNN
# against (Table I: CAPT 0.70, GNN (TD3) 0.76).
REFERENCE = "capt"


def _image(path: str, out_dir: str, caption: str) -> str:
    return f"![{caption}]({os.path.relpath(path, out_dir)})\n\n*{caption}*\n"


def _label(row: dict) -> str:
    label = policy_names.paper_label(row["policy"], row.get("stage"))
    return f"{label} (`{row['policy']}`)" if label else f"`{row['policy']}`"


def summary(results: dict, policy: str) -> str:
    """One line: the learned `policy` of Table I's `results` against the best baseline but
    the LSAP expert (the policy it imitates), by the paired difference on the same worlds."""
    rows = {r["policy"]: r for r in results["rows"]}
    baselines = [r for n, r in rows.items() if policy_names.is_baseline(n) and n != "lsap"]
    best = max(baselines, key=lambda r: r["discounted_coverage"])
    learned = rows[policy]
    paired = stats.paired_fields(learned, best, results["config"]["seed"])
    low, high = paired["discounted_coverage_paired_ci95"]
    verdict = (
        "above zero"
        if low > 0
        else "below zero"
        if high < 0
        else "not resolved: the interval holds zero"
    )
    return (
        f"**Summary.** {_label(learned)} reaches a discounted coverage of "
        f"{learned['discounted_coverage']:.3f} against {best['discounted_coverage']:.3f} "
        f"of {_label(best)}, the best baseline after the LSAP expert: paired difference "
        f"{tables.format_paired(paired, 'discounted_coverage', 3)} ({verdict}), and "
        f"{tables.format_paired(paired, 'collisions', 2)} collisions per simulation, over "
        f"the same {paired['paired_num_sims']} worlds.\n"
    )


def delay_table(results: dict) -> str:
    """The delay evaluation's table, a policy that exchanges no messages (the same at every
    interval) listed once."""
    rows, once = tables.distinct_delay_rows(results["rows"])
    note = (
        f"\n{', '.join(once)}: no messages, the same numbers at every interval (shown once).\n"
        if once
        else ""
    )
    return tables.format_table(rows) + note


def write_report(
    workdir: str,
    num_sims: int = 50,
    grid_policy: str = "",
    log=print,
    table1_overrides: dict | None = None,
    grid_overrides: dict | None = None,
    out: str = "",
    scenarios_overrides: dict | None = None,
    delay_overrides: dict | None = None,
) -> str:
    """Runs Table I and the grid for the checkpoints in `workdir`; returns report.md's path.

    *_overrides: fields of the evaluation config (`default_config`) to change
    in each evaluation (the tests use them to shrink the world); the scenarios and delay
    evaluations start from Table I's config, with their own overrides on top.
    """
    stages = _trained_stages(workdir)
    out = out or os.path.join(workdir, "paper")
    learned = [policy_names.learned_name(s) for s in stages]
    started = time.time()
    table1 = _table1_config(workdir, num_sims, learned, table1_overrides)
    grid = default_config("grid")
    grid.update(  # CAPT beside the learned policy: the grid's Δ map (delta_vs_capt.png)
        policies=f"{grid_policy or learned[-1]},{REFERENCE}",
        checkpoint=workdir,
        num_sims=num_sims,
        reference=REFERENCE,
        **(grid_overrides or {}),
    )
    evaluations = {
        "table1": table1,
        "grid": grid,
        "scenarios": _scenarios_config(table1, scenarios_overrides),
        "delay": _delay_config(table1, grid, delay_overrides),
    }
    evaluations = {name: EvalParams.from_config(c) for name, c in evaluations.items()}
    for params in evaluations.values():  # all refused before any runs
        plans.make_plan(params)
    _evaluate_all(evaluations, out, num_sims, log)
    curves = _copy_training_curves(workdir, stages, out)
    sections = [
        f"# Reproduction of the paper from `{workdir}`\n",
        f"Generated by `python -m umpjax.report --workdir={workdir} --num_sims={num_sims}` in "
        f"{(time.time() - started) / 60:.1f} min; {num_sims} simulations per cell.\n",
        summary(results_files.load_results(os.path.join(out, "table1")), learned[-1]),
        *_table1_sections(evaluations["table1"], out),
        *_grid_sections(evaluations["grid"], out),
        *_scenarios_and_delay_sections(evaluations["scenarios"], out),
        "## Training (Fig. 2)\n",
        *[
            _image(path, out, f"Fig. 2: training curves, {os.path.basename(path)[9:-4]}")
            for path in curves
        ],
        *_animations(evaluations["table1"], out),
    ]
    path = os.path.join(out, "report.md")
    with workdirs.atomic_write(path) as f:
        f.write("\n".join(sections))
    log(f"wrote {path}")
    return path


def _trained_stages(workdir: str) -> list[str]:
    """The stages `workdir` holds checkpoints of; refused in one line when it has none or
    a training still runs in it (its tables would mix the epochs each evaluation found)."""
    stages = checkpoints.trained_stages(workdir)
    if not stages:
        raise FileNotFoundError(f"workdir={workdir!r}: no checkpoints; run train.py first")
    owner = trained.training_owner(workdir)
    if owner is not None:
        raise ValueError(
            f"workdir={workdir!r}: in use by process {owner}, a training still running; "
            f"make its report when it has finished"
        )
    return stages


def _table1_config(workdir: str, num_sims: int, learned: list[str], overrides: dict | None):
    """Table I's evaluation config: every baseline and learned policy, paired with CAPT."""
    table1 = default_config()
    table1.update(
        # and the baselines of the modules of --import (`umpjax.extensions`)
        policies=",".join(
            ["lsap", "capt", *learned, "hop0", "hop1", *extensions.IMPORTED_BASELINES]
        ),
        checkpoint=workdir,
        num_sims=num_sims,
        reference=REFERENCE,
        **(overrides or {}),
    )
    return table1


def _scenarios_config(table1, overrides: dict | None):
    """Table I's config in every start layout (`layouts.LAYOUTS`; a sized one at each of
    `CLUSTER_SIZES` that divides N), without animations."""
    n_agents = int(table1.n_agents)
    scenarios = table1.copy_and_resolve_references()
    names = [
        name
        for kind, layout in layouts.LAYOUTS.items()
        for name in (
            [f"{kind}_{c}" for c in CLUSTER_SIZES if n_agents % c == 0] if layout.sized else [kind]
        )
    ]
    scenarios.update({"scenario": ",".join(names), "gif": False, **(overrides or {})})
    return scenarios


def _delay_config(table1, grid, overrides: dict | None):
    """Table I's config for the grid's learned policy and hop0 at every `COMM_INTERVALS`."""
    delay = table1.copy_and_resolve_references()
    delay.update(
        {
            "policies": f"{grid.policies.split(',')[0]},hop0",
            "comm_interval": COMM_INTERVALS,
            "gif": False,
            "reference": "",  # capt does not take a delay
            **(overrides or {}),
        }
    )
    return delay


def _evaluate_all(evaluations: dict[str, EvalParams], out: str, num_sims: int, log) -> None:
    """Each evaluation into its folder of `out`, each announced in one line."""
    table1, grid = evaluations["table1"], evaluations["grid"]
    scenarios, delay = evaluations["scenarios"], evaluations["delay"]
    announce = {
        "table1": f"Table I: {table1.policies} at N={table1.n_agents}, ρ={table1.density}, "
        f"{num_sims} simulations",
        "grid": f"grid: {grid.policies} over N={grid.n_agents} × ρ={grid.density}",
        "scenarios": f"scenarios: {scenarios.policies} in {scenarios.scenario}",
        "delay": f"delay: {delay.policies} at comm_interval={delay.comm_interval} s",
    }
    for name, params in evaluations.items():
        log(announce[name])
        evaluation.evaluate(params, os.path.join(out, name), log=log)


def _copy_training_curves(workdir: str, stages: list[str], out: str) -> list[str]:
    """The training curves (Fig. 2) of `workdir`'s stages copied into `out`; their paths."""
    curves = []
    for stage in stages:
        src = os.path.join(workdir, f"training_{stage}.png")
        if os.path.exists(src):
            with workdirs.staged(out) as staging:  # copied whole, or not at all
                shutil.copy(src, staging)
            curves.append(os.path.join(out, f"training_{stage}.png"))
    return curves


def _read(out: str, *parts: str) -> str:
    with open(os.path.join(out, *parts)) as f:
        return f.read()


def _table1_sections(table1: EvalParams, out: str) -> list[str]:
    """Table I and Fig. 3."""
    return [
        f"## Table I (N = {table1.n_agents}, ρ = {table1.density})\n",
        _read(out, "table1", "table.md"),
        _image(
            os.path.join(out, "table1", "coverage.png"),
            out,
            "Fig. 3: coverage c(t), mean, ± std over simulations (faint) and the 95 % "
            "interval of the mean (dark)",
        ),
    ]


def _grid_sections(grid: EvalParams, out: str) -> list[str]:
    """Table II (and the learned policy's beside the paper's), the coverage grid, Fig. 6,
    the Δ map and Figs. 4–5."""
    grid_policy = grid.policies.split(",")[0]
    grid_results = results_files.load_results(os.path.join(out, "grid"))
    beside_paper = tables.format_paper_table2(grid_results, grid_policy)
    figures = [
        ("coverage_heatmap.png", "Fig. 6: discounted coverage over team size and density"),
        (
            f"delta_vs_{REFERENCE}.png",
            f"discounted coverage minus {REFERENCE.upper()}'s on the same worlds, per cell, "
            f"with its paired 95 % interval (bold: the interval excludes 0)",
        ),
        ("coverage_by_n.png", "Fig. 4: coverage by team size at ρ = 1"),
        ("coverage_by_density.png", "Fig. 5: coverage by density at N = 100"),
    ]
    return [
        _read(out, "grid", "table2.md"),
        *(
            [f"### {grid_policy} beside the paper's Table II\n", beside_paper]
            if beside_paper
            else []
        ),
        _read(out, "grid", "coverage_grid.md"),
        *[_image(os.path.join(out, "grid", name), out, caption) for name, caption in figures],
    ]


def _scenarios_and_delay_sections(scenarios: EvalParams, out: str) -> list[str]:
    """The start layouts' table, and the delay's table and plot."""
    delay_plot = os.path.join(out, "delay", "delay.png")
    return [
        "## Start layouts (docs/design.md §3)\n",
        _read(out, "scenarios", "scenarios.md" if "," in scenarios.scenario else "table.md"),
        "## Communication delay (docs/design.md §8)\n",
        delay_table(results_files.load_results(os.path.join(out, "delay"))),
        *(
            [
                _image(
                    delay_plot,
                    out,
                    "discounted coverage and collisions against the communication interval",
                )
            ]
            if os.path.exists(delay_plot)
            else []
        ),
    ]


def _animations(table1: EvalParams, out: str) -> list[str]:
    """The animations section: one rollout of each Table I policy that has one."""
    animations = [
        _image(os.path.join(out, "table1", f"rollout_{p}.gif"), out, f"one rollout of {p}")
        for p in table1.policies.split(",")
        if os.path.exists(os.path.join(out, "table1", f"rollout_{p}.gif"))
    ]
    return ["## Animations\n", *animations] if animations else []


def main() -> None:
    """The command (`python -m umpjax.report`, `umpjax-report`, `make paper`): defines its
    flags, so that importing this module defines none, then parses them and runs."""
    extensions.define_and_load()
    flags.DEFINE_string(
        "workdir", None, "The --workdir of a train.py run, or a shipped policy's name (edge)."
    )
    flags.DEFINE_string("out", "", "Output directory (default: <workdir>/paper).")
    flags.DEFINE_integer("num_sims", 50, "Simulations per cell (paper: 50).")
    flags.DEFINE_string("grid_policy", "", "Learned policy of the grid (default: latest stage).")
    flags.mark_flags_as_required(["workdir"])
    cli.describe(__doc__, ["workdir", "out", "num_sims", "grid_policy", extensions.FLAG])

    def run(argv):
        del argv
        logging.set_verbosity(logging.ERROR)
        write_report(
            pretrained.resolve(flags.FLAGS.workdir),
            flags.FLAGS.num_sims,
            flags.FLAGS.grid_policy,
            out=flags.FLAGS.out,
        )

    cli.run(run)


if __name__ == "__main__":
    main()

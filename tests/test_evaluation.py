"""Evaluation (docs/design.md §13, §14): results.json rows, grids, pairing, validation, and
the pictures."""

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from umpjax.configs import evaluate as evaluate_config
from umpjax.evaluation import cells, evaluation, plans, results_files
from umpjax.evaluation.params import EvalParams
from umpjax.policies import policies, policy_names
from umpjax.reporting import charts, figures, gifs, paper, stats, training_curves
from umpjax.reporting.grid import Grid
from umpjax.sim import metrics
from umpjax.sim.world import WorldParams

CORE_KEYS = {
    "policy",
    "n_agents",
    "density",
    "num_sims",
    "discounted_coverage",
    "discounted_coverage_std",
    "collisions",
    "collisions_std",
    "near_collisions",
    "near_collisions_std",
}


def tiny_params(**overrides) -> EvalParams:
    """hop0 at N = 6, ρ = 1: 2 simulations of 10 steps; `overrides` of the config's fields
    (configs/evaluate.py), validated as the command line validates them."""
    config = evaluate_config.get_config()
    config.update(policies="hop0", n_agents="6", density="1.0", num_sims=2, horizon=10, gif=False)
    config.update(**overrides)
    return EvalParams.from_config(config)


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """hop0 on a 2×2 grid (N=6, 8 × ρ=0.5, 1), with an animation of the first cell."""
    workdir = str(tmp_path_factory.mktemp("grid"))
    params = tiny_params(n_agents="6,8", density="0.5,1", gif=True)
    return workdir, evaluation.evaluate(params, workdir, log=lambda *a: None)


def test_results_json_rows_hold_the_core_fields(grid):
    workdir, results = grid
    with open(os.path.join(workdir, "results.json")) as f:
        on_disk = json.load(f)
    assert on_disk["rows"] == results["rows"]
    for row in on_disk["rows"]:
        assert CORE_KEYS <= set(row), CORE_KEYS - set(row)
        assert isinstance(row["policy"], str) and isinstance(row["n_agents"], int)
        assert isinstance(row["density"], float) and row["num_sims"] == 2
        assert 0 <= row["discounted_coverage"] <= 1 and row["collisions"] >= 0
        assert row["collisions_per_100"] == pytest.approx(
            row["collisions"] / (row["n_agents"] / 100)
        )


def test_a_grid_has_one_row_per_policy_and_cell(grid):
    _, results = grid
    cells = [(r["policy"], r["n_agents"], r["density"]) for r in results["rows"]]
    assert sorted(cells) == sorted(("hop0", n, d) for n in (6, 8) for d in (0.5, 1.0))


def test_a_grid_writes_tables_figures_and_curves(grid):
    workdir, _ = grid
    for name in (
        "table.md",
        "table2.md",
        "table2.csv",
        "coverage_grid.md",
        "coverage_grid.csv",
        "coverage.png",
        "coverage_by_n.png",
        "coverage_by_density.png",
        "coverage_heatmap.png",
        "rollout_hop0.gif",
    ):
        assert os.path.getsize(os.path.join(workdir, name)) > 0, name
    with open(os.path.join(workdir, "table2.csv")) as f:
        assert f.read().splitlines()[0] == "policy,density,N=6,N=8"
    curves = np.load(os.path.join(workdir, "coverage.npz"))
    assert curves["mean"].shape == curves["std"].shape == (4, 11)  # rows × (T+1)
    assert curves["ci95"].shape == (4, 2, 11)  # rows × [low, high] × (T+1)
    assert np.all(curves["ci95"][:, 0] <= curves["mean"] + 1e-12)
    assert np.all(curves["mean"] <= curves["ci95"][:, 1] + 1e-12)
    assert list(curves["policy"]) == ["hop0"] * 4
    # The curves reproduce the rows: Σ γ^t c(t) / Σ γ^t is the discounted coverage.
    weights = 0.99 ** np.arange(11)
    row = json.load(open(os.path.join(workdir, "results.json")))["rows"][0]
    assert curves["mean"][0] @ weights / weights.sum() == pytest.approx(
        row["discounted_coverage"], abs=1e-6
    )
    os.remove(os.path.join(workdir, "coverage_heatmap.png"))
    assert os.path.join(workdir, "coverage_heatmap.png") in results_files.redraw_figures(workdir)
    assert os.path.getsize(os.path.join(workdir, "coverage_heatmap.png")) > 0


# The next tests share one compiled cell (hop0, N=6, ρ=1, one simulation; the evaluation
# keeps compiled baselines), so that only the seed changes between their runs.


def _rows(tmp_path, **overrides):
    params = tiny_params(num_sims=1, **overrides)
    workdir = tmp_path / "_".join(f"{k}{v}" for k, v in overrides.items())
    results = evaluation.evaluate(params, str(workdir), log=lambda *a: None)
    return [{k: v for k, v in r.items() if "seconds" not in k} for r in results["rows"]]


def test_the_same_seed_gives_the_same_numbers_and_a_new_seed_new_ones(tmp_path):
    first = _rows(tmp_path, seed=0)
    assert _rows(tmp_path, seed=0) == first
    assert _rows(tmp_path, seed=1) != first


def test_one_simulation_has_zero_std(tmp_path):
    (row,) = _rows(tmp_path, seed=3)
    assert row["num_sims"] == 1
    assert row["discounted_coverage_std"] == row["collisions_std"] == 0.0
    assert row["near_collisions_std"] == 0.0
    assert row["collisions_ci95"] == [row["collisions"]] * 2


def test_the_intervals_are_a_seeded_bootstrap_of_the_simulations(tmp_path):
    """Each *_ci95 field is the 2.5 and 97.5 percentiles of the means of 10,000 resamples
    (with replacement) of the cell's simulations, drawn from default_rng(seed)."""
    num_sims, seed = 7, 5
    results = evaluation.evaluate(
        tiny_params(num_sims=num_sims, seed=seed), str(tmp_path), log=lambda *a: None
    )
    (row,) = results["rows"]
    params = WorldParams(n_agents=6, density=1.0, horizon=10)
    cell = cells.run_cell(lambda _: policies.hop0(params), params, seed, num_sims, chunk=50)
    per_simulation = dict(cell.summary, collisions_per_100=cell.summary["collisions"] / 0.06)
    picks = np.random.default_rng(seed).integers(0, num_sims, (10_000, num_sims))
    for metric, values in per_simulation.items():
        direct = np.percentile(values[picks].mean(axis=1), [2.5, 97.5])
        np.testing.assert_allclose(row[f"{metric}_ci95"], direct, rtol=1e-12, atol=1e-12)
        assert row[f"{metric}_ci95"][0] <= row[metric] <= row[f"{metric}_ci95"][1]
    curves = np.load(os.path.join(tmp_path, "coverage.npz"))
    direct = np.percentile(cell.coverage[picks].mean(axis=1), [2.5, 97.5], axis=0)
    np.testing.assert_allclose(curves["ci95"][0], direct, rtol=1e-12, atol=1e-12)
    table = open(os.path.join(tmp_path, "table.md")).read()
    low, high = row["discounted_coverage_ci95"]
    assert f"{row['discounted_coverage']:.3f} ± " in table and f"[{low:.3f}, {high:.3f}]" in table


def test_simulation_keys_depend_on_the_cell_only():
    keys = cells.cell_keys(0, 100, 1.0, 5)
    np.testing.assert_array_equal(keys[:3], cells.cell_keys(0, 100, 1.0, 3))
    assert not np.array_equal(keys, cells.cell_keys(0, 100, 2.0, 5))
    assert not np.array_equal(keys, cells.cell_keys(0, 50, 1.0, 5))
    assert not np.array_equal(keys, cells.cell_keys(1, 100, 1.0, 5))


def test_a_cell_runs_in_equal_chunks_compiled_once(tmp_path):
    """5 simulations in chunks of at most 4 are two calls of 3 (one compiled shape): a
    later cell of 3 simulations in one call of 3 finds it compiled."""

    def row(name, **overrides):
        params = tiny_params(n_agents="7", **overrides)
        (row,) = evaluation.evaluate(params, str(tmp_path / name), log=lambda *a: None)["rows"]
        return row

    first = row("a", num_sims=5, chunk=4)
    assert first["num_sims"] == 5 and first["compile_seconds"] > 0
    assert row("b", num_sims=3, chunk=3)["compile_seconds"] == 0.0


def test_the_lsap_expert_faces_the_same_worlds_as_hop0_and_converges(tmp_path):
    """Paired comparison: every policy of a cell starts from the same worlds, so the mean
    c(0) is the same for all."""
    workdir = str(tmp_path)
    results = evaluation.evaluate(tiny_params(policies="lsap,hop0"), workdir, log=lambda *a: None)
    rows = {r["policy"]: r for r in results["rows"]}
    assert set(rows) == {"lsap", "hop0"}
    assert rows["lsap"]["solver_converged"] == 1.0
    assert rows["lsap"]["collisions"] <= rows["hop0"]["collisions"]
    c0 = np.load(os.path.join(workdir, "coverage.npz"))["mean"][:, 0]
    np.testing.assert_allclose(c0, c0[0])


# (overrides of tiny_params, what the one-line error must name)
BAD_EVALUATION_FIELDS = [
    (dict(policies="hop0,astar"), "astar"),
    (dict(policies=""), "policies"),
    (dict(n_agents="abc"), "abc"),
    (dict(n_agents="10,2.5"), "2.5"),
    (dict(n_agents=""), "n_agents"),
    (dict(density="0.5,-1"), "-1"),
    (dict(density="100"), "density=100.0"),
    (dict(num_sims=0), "num_sims=0"),
    (dict(chunk=0), "chunk=0"),
    (dict(n_agents="3", k=3), "k=3"),
    (dict(policies="gnn"), "checkpoint"),
    (dict(policies="gnn_td3", checkpoint="/no/such/dir"), "/no/such/dir"),
    (dict(horizon=100_000_000), "horizon=100000000: must be an integer between 1 and 100000"),
    (
        dict(n_agents="10000000"),
        "n_agents=10000000, horizon=10: a compiled call of 2 simulations: needs about",
    ),
    (
        dict(policies="lsap", n_agents="100000"),
        "n_agents=100000, horizon=10: a compiled call of 2 simulations: needs about",
    ),
    (dict(scenario="uniform,square"), "scenario='square': unknown; allowed: uniform"),
    (dict(scenario="clusters_4"), "scenario='clusters_4'"),
    (dict(comm_interval="0,-0.1"), "'-0.1' is not a non-negative number"),
    (dict(comm_interval="0.25"), "comm_interval=0.25: must be 0 (every step) or a positive"),
    (dict(policies="hop0,lsap,hop1", comm_interval="0,0.5"), "lsap, hop1 do not model a"),
    (dict(comm_interval="0,1e30"), "1e+30 is longer than the horizon (10 steps of dt=0.1 = 1 s)"),
    (dict(comm_interval="1e-12"), "1e-12 is less than one step of dt=0.1; give 0"),
    (dict(comm_interval="0.1,0.10000001"), "0.1 and 0.10000001 are the same interval, 1 step of"),
    (dict(reference="lsap"), "reference='lsap': must be one of policies='hop0', or ''"),
    (dict(num_sims=10**9), "num_sims=1000000000, horizon=10, 1 cells: the simulations'"),
    (dict(seed=99999999999999999999), "seed=99999999999999999999: must be an integer between"),
    (dict(nagents=5), "nagents: no such config field"),
]


@pytest.mark.parametrize("overrides, named", BAD_EVALUATION_FIELDS)
def test_bad_configs_are_refused_naming_the_value(overrides, named):
    with pytest.raises(ValueError) as error:
        plans.make_plan(tiny_params(**overrides))
    message = str(error.value)
    assert named in message and "\n" not in message, message


def test_the_settings_are_one_typed_block_with_the_training_validators():
    params = EvalParams.from_config(evaluate_config.get_config())
    assert params == EvalParams()  # configs/evaluate.py holds EvalParams' defaults
    assert evaluate_config.get_config().to_dict() == params.to_config_dict()
    with pytest.raises(ValueError, match=r"^num_sims=0: must be an integer >= 1$"):
        dataclasses.replace(params, num_sims=0)  # hparams.COUNT, as il.epochs=0
    assert plans.make_plan(params).grid.cells == [(100, 1.0, "uniform", 0.0)]


def test_evaluate_takes_the_validated_params_not_a_config(tmp_path):
    """A config is validated once, at the command line (`EvalParams.from_config`)."""
    message = r"^params=ConfigDict: not an EvalParams; validate a config with EvalParams\.from"
    with pytest.raises(TypeError, match=message):
        evaluation.evaluate(evaluate_config.get_config(), str(tmp_path), log=lambda *a: None)
    assert os.listdir(tmp_path) == []


def test_config_variants():
    plan = plans.make_plan(EvalParams.from_config(evaluate_config.get_config()))
    assert plan.grid.cells == [(100, 1.0, "uniform", 0.0)]
    plan = plans.make_plan(EvalParams.from_config(evaluate_config.get_config("grid")))
    grid = plan.grid
    assert grid.n_agents == (20, 50, 100, 200, 500)
    assert grid.densities == (0.2, 0.5, 1.0, 2.0, 5.0) and len(grid.cells) == 25
    assert grid.policies == ("lsap", "capt", "hop0", "hop1")
    with pytest.raises(ValueError, match="variant"):
        evaluate_config.get_config("nope")


def test_paper_numbers_go_beside_the_matching_cells():
    spec_world = WorldParams()
    lsap = paper.paper_values("LSAP", spec_world)
    assert lsap["paper_discounted_coverage"] == 0.84 and lsap["paper_reference"] == "LSAP"
    assert paper.paper_values("LSAP", spec_world.replace(n_agents=50)) == {}
    assert paper.paper_values("LSAP", spec_world.replace(horizon=50)) == {}
    assert paper.paper_values(None, spec_world) == {}
    rl = paper.paper_values("GNN (TD3)", spec_world.replace(n_agents=500, density=0.2))
    assert rl == {"paper_collisions_per_100": 57.76, "paper_reference": "GNN (TD3)"}


def test_policy_names_parse_label_and_map_stages():
    assert policy_names.is_baseline("hop0") and policy_names.is_baseline("hop12")
    assert not (policy_names.is_baseline("hop01") or policy_names.is_baseline("hopx"))
    assert policy_names.is_baseline("capt") and not policy_names.is_baseline("gnn")
    assert policy_names.learned_name("apg") == "gnn_apg"
    with pytest.raises(ValueError, match="stage='foo'"):
        policy_names.learned_name("foo")
    # gnn is labelled by the stage it loaded; gnn_<stage> by its own
    assert policy_names.paper_label("gnn", "td3") == policy_names.paper_label("gnn_td3")
    assert policy_names.paper_label("gnn_td3") == "GNN (TD3)"
    assert policy_names.paper_label("hop1") == "1-Hop"
    assert policy_names.paper_label("hop2") is None
    assert "gnn_apg" in policy_names.unknown("astar")


def test_the_report_and_the_evaluation_do_not_import_the_configs_package():
    code = (
        "import sys, umpjax.paper_report, umpjax.evaluation.evaluation; "
        "assert not [m for m in sys.modules if m.split('.')[0] == 'configs'], 'configs'"
    )
    subprocess.run(
        [sys.executable, "-c", code],
        check=True,
        cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
    )


def test_plots_write_files(tmp_path):
    rng = np.random.default_rng(0)
    mean = np.linspace(0, 0.8, 21)
    curves = {
        "a": (mean, 0.1 + 0 * mean, np.stack([mean - 0.02, mean + 0.02])),
        "b": (mean / 2, 0.05 + 0 * mean, np.stack([mean / 2 - 0.01, mean / 2 + 0.01])),
    }
    paths = [
        charts.plot_coverage(curves, 0.1, str(tmp_path / "c.png"), title="t"),
        charts.plot_coverage_by({"a": curves, "b": curves}, 0.1, str(tmp_path / "by.png")),
        charts.plot_heatmap(rng.random((2, 3)), [20, 50, 100], [0.5, 1.0], str(tmp_path / "h.png")),
        charts.plot_heatmap(
            {"a": rng.random((2, 3)), "b": rng.random((2, 3))},
            [20, 50, 100],
            [0.5, 1.0],
            str(tmp_path / "h2.png"),
        ),
    ]
    csv_path = tmp_path / "log.csv"
    csv_path.write_text(
        "epoch,stage,loss,coverage,collisions\n"
        + "".join(f"{e},il,{1 / (e + 1)},{e / 20},{20 - e}\n" for e in range(20))
    )
    paths.append(training_curves.plot_training_curves(str(csv_path), str(tmp_path / "train.png")))
    paths.append(
        training_curves.plot_training_curves(
            {"epoch": range(5), "loss": [3, 2, 1, 1, 1]}, str(tmp_path / "train2.png")
        )
    )
    positions = rng.random((9, 5, 2)) * 2
    paths.append(
        gifs.animate_rollout(
            positions, rng.random((5, 2)) * 2, 0.05, 0.2, 2.0, 2, str(tmp_path / "r.gif"), stride=4
        )
    )
    for path in paths:
        assert os.path.getsize(path) > 0, path
    with open(tmp_path / "r.gif", "rb") as f:
        assert f.read(6) in (b"GIF87a", b"GIF89a")
    with open(tmp_path / "c.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_rolling_mean_is_trailing():
    np.testing.assert_allclose(training_curves.rolling_mean(np.arange(5.0), 3), [0, 0.5, 1, 2, 3])


def test_successive_runs_merge_their_rows_into_results_json(tmp_path):
    workdir = str(tmp_path)
    quiet = dict(log=lambda *a: None)
    first = evaluation.evaluate(tiny_params(num_sims=1), workdir, **quiet)["rows"]
    evaluation.evaluate(tiny_params(num_sims=1, policies="lsap"), workdir, **quiet)
    again = evaluation.evaluate(tiny_params(num_sims=1), workdir, **quiet)["rows"]  # replaced
    assert [(r["policy"], r["n_agents"]) for r in again] == [("hop0", 6), ("lsap", 6)]
    assert again[0]["discounted_coverage"] == first[0]["discounted_coverage"]
    curves = np.load(os.path.join(workdir, "coverage.npz"))
    assert list(curves["policy"]) == ["hop0", "lsap"] and curves["mean"].shape == (2, 11)
    assert "| lsap |" in open(os.path.join(workdir, "table.md")).read()


def test_results_of_another_world_are_not_merged(tmp_path):
    workdir = str(tmp_path)
    evaluation.evaluate(tiny_params(num_sims=1), workdir, log=lambda *a: None)
    before = open(os.path.join(workdir, "results.json")).read()
    with pytest.raises(ValueError, match=r"another config: horizon=12 \(was 10\); use a new"):
        evaluation.evaluate(tiny_params(num_sims=1, horizon=12), workdir, log=lambda *a: None)
    assert open(os.path.join(workdir, "results.json")).read() == before


def test_an_evaluation_workdir_in_use_is_refused(tmp_path):
    (tmp_path / ".lock").write_text(f"{os.getpid()}\n")
    with pytest.raises(ValueError, match=f"in use by process {os.getpid()}"):
        evaluation.evaluate(tiny_params(num_sims=1), str(tmp_path), log=lambda *a: None)
    assert os.listdir(tmp_path) == [".lock"]


def _checkpoint_config(tmp_path, text=None, **world):
    from tiny_configs import tiny_config as training_config

    config = training_config()
    config.world.update(world)
    (tmp_path / "config.json").write_text(text if text is not None else config.to_json())
    return str(tmp_path)


def test_a_policy_trained_with_another_k_is_refused_in_one_line(tmp_path):
    checkpoint = _checkpoint_config(tmp_path, k=2)
    with pytest.raises(ValueError) as error:
        plans.make_plan(tiny_params(policies="gnn", checkpoint=checkpoint))
    assert str(error.value) == (
        f"k=3: the policies in checkpoint={checkpoint!r} were trained "
        f"with world.k=2; evaluate with --config.k=2"
    )


def test_learned_policies_observe_the_goals_their_checkpoint_was_trained_with(tmp_path):
    """goal_sensing '' takes the checkpoint's; a value evaluates the policy under it."""
    import shutil

    checkpoint = str(tmp_path / "free")
    shutil.copytree(
        os.path.join(os.path.dirname(__file__), os.pardir, "pretrained", "cpu"), checkpoint
    )
    with open(os.path.join(checkpoint, "config.json")) as f:
        config = json.load(f)
    config["world"]["goal_sensing"] = "free"
    with open(os.path.join(checkpoint, "config.json"), "w") as f:
        json.dump(config, f)
    for sensing, expected in (("", "free"), ("nearest", "nearest")):
        params = tiny_params(policies="gnn,hop0", checkpoint=checkpoint, goal_sensing=sensing)
        assert plans.make_plan(params).world.goal_sensing == expected
    assert plans.make_plan(tiny_params()).world.goal_sensing == "nearest"  # no checkpoint
    with pytest.raises(ValueError, match="^goal_sensing='free': .* n_agents < 1000"):
        plans.make_plan(tiny_params(policies="gnn", checkpoint=checkpoint, n_agents="6,1000"))
    with pytest.raises(ValueError, match="^goal_sensing='all': allowed: '' .*, nearest, free$"):
        tiny_params(goal_sensing="all")


def test_a_garbage_config_json_in_the_checkpoint_names_the_file(tmp_path):
    checkpoint = _checkpoint_config(tmp_path, text="garbage")
    with pytest.raises(ValueError, match=str(tmp_path / "config.json")):
        plans.make_plan(tiny_params(policies="gnn", checkpoint=checkpoint))


@pytest.fixture(scope="module")
def axes(tmp_path_factory):
    """hop0 over two scenarios × two communication intervals (N = 6, ρ = 1)."""
    workdir = str(tmp_path_factory.mktemp("axes"))
    params = tiny_params(scenario="uniform,two_lines", comm_interval="0,0.2")
    return workdir, evaluation.evaluate(params, workdir, log=lambda *a: None)


def test_scenario_and_comm_interval_are_grid_axes_carried_by_the_rows(axes, grid):
    workdir, results = axes
    cells = [(r["scenario"], r["comm_interval"]) for r in results["rows"]]
    assert cells == [("uniform", 0.0), ("uniform", 0.2), ("two_lines", 0.0), ("two_lines", 0.2)]
    assert results["config"]["world"]["scenario"] == ["two_lines", "uniform"]
    assert results["config"]["world"]["comm_interval"] == [0.0, 0.2]
    # the default cell is the evaluation of before, to the bit
    default = next(r for r in grid[1]["rows"] if (r["n_agents"], r["density"]) == (6, 1.0))
    for metric in metrics.METRICS:
        assert results["rows"][0][metric] == default[metric]
    # hop0 exchanges no messages: a delay changes nothing
    assert results["rows"][1]["discounted_coverage"] == default["discounted_coverage"]
    with open(os.path.join(workdir, "scenarios.md")) as f:
        table = f.read()
    assert "| hop0 | " in table and "`two_lines`" in table
    assert os.path.exists(os.path.join(workdir, "delay.png"))
    # the layouts drawn, and c(t) of each layout beside the others
    for figure in ("layouts.png", "coverage_by_scenario.png"):
        assert os.path.getsize(os.path.join(workdir, figure)) > 0, figure
    assert len(results_files.load_curves(workdir)) == 4
    assert "delay.png" in " ".join(results_files.redraw_figures(workdir))


def test_the_delta_map_pairs_each_learned_policy_with_capt_cell_by_cell(tmp_path, monkeypatch):
    """`delta_vs_capt.png`: a cell paired with CAPT shows its own paired fields, a cell
    with per-simulation numbers is paired on the spot (the same numbers as the tables'
    `paired_fields`), a cell with neither is blank; baselines get no panel."""
    grid = Grid(policies=("capt", "hop0", "gnn"), n_agents=(6, 8), densities=(1.0,))
    worlds = {"discounted_coverage": [0.5, 0.6, 0.7], "collisions": [0, 1, 2]}
    per_simulation = {m: worlds.get(m, [0.0, 0.0, 0.0]) for m in stats.per_simulation_metrics()}
    base = {"density": 1.0, "num_sims": 3, "scenario": "uniform", "comm_interval": 0.0}
    rows = [
        {**base, "policy": "capt", "n_agents": 6},
        {**base, "policy": "hop0", "n_agents": 6},
        {
            **base,
            "policy": "gnn",
            "n_agents": 6,
            "paired_reference": "capt",
            "discounted_coverage_paired_diff": 0.05,
            "discounted_coverage_paired_ci95": [0.01, 0.09],
        },
        {**base, "policy": "capt", "n_agents": 8, "per_simulation": per_simulation},
        {**base, "policy": "hop0", "n_agents": 8},
        {
            **base,
            "policy": "gnn",
            "n_agents": 8,
            "per_simulation": {**per_simulation, "discounted_coverage": [0.6, 0.6, 0.9]},
        },
    ]
    drawn = {}
    monkeypatch.setattr(charts, "plot_paired_heatmap", lambda deltas, *a: drawn.update(deltas))
    figures.paired_heatmap(rows, grid, str(tmp_path))
    assert list(drawn) == ["gnn"]
    mean, interval = drawn["gnn"]
    expected = stats.paired_fields(rows[5], rows[3], 0)
    np.testing.assert_allclose(mean, [[0.05, expected["discounted_coverage_paired_diff"]]])
    np.testing.assert_allclose(mean[0, 1], 0.1)
    np.testing.assert_allclose(interval[:, 0, 0], [0.01, 0.09])
    np.testing.assert_allclose(interval[:, 0, 1], expected["discounted_coverage_paired_ci95"])
    monkeypatch.undo()
    nan = np.full((1, 2), np.nan)
    path = charts.plot_paired_heatmap(
        {"gnn": (mean, interval), "blank": (nan, np.stack([nan, nan]))},
        [6, 8],
        [1.0],
        str(tmp_path / "delta.png"),
        "capt",
    )
    assert os.path.getsize(path) > 0
    with pytest.raises(ValueError, match="panel 'gnn' has shapes"):
        charts.plot_paired_heatmap({"gnn": (mean.T, interval)}, [6, 8], [1.0], path, "capt")


def test_a_checkpoint_that_is_no_workdir_is_refused_with_baselines_alone(tmp_path):
    missing = str(tmp_path / "missing")
    with pytest.raises(ValueError, match=f"^checkpoint={missing!r}: no such directory$"):
        plans.make_plan(tiny_params(checkpoint=missing))  # hop0 alone
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"^checkpoint='.*empty': no config.json there; pass"):
        plans.make_plan(tiny_params(checkpoint=str(tmp_path / "empty")))
    (tmp_path / "empty" / "config.json").write_text('{"seed": 0}')  # not train.py's
    with pytest.raises(ValueError, match=r"empty/config.json: not a training config written by"):
        plans.make_plan(tiny_params(checkpoint=str(tmp_path / "empty")))
    assert plans.make_plan(tiny_params(checkpoint=_checkpoint_config(tmp_path))).checkpoint

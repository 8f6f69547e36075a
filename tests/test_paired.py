"""Paired comparison (docs/design.md §14): per-simulation metrics in every row, and the mean
paired difference to the `reference` policy with its bootstrap interval."""

import dataclasses
import json
import os
import shutil

import numpy as np
import pytest
from test_evaluation import tiny_params

from umpjax.evaluation import evaluation, plans
from umpjax.reporting import stats, tables
from umpjax.sim.world import WorldParams

SEED, SIMS = 3, 2  # the shapes test_evaluation.py compiled
QUIET = dict(log=lambda *a: None)


@pytest.fixture(scope="module")
def paired(tmp_path_factory):
    """hop0 against the reference lsap (N = 6, ρ = 1, 2 simulations)."""
    workdir = str(tmp_path_factory.mktemp("paired"))
    params = tiny_params(policies="hop0,lsap", reference="lsap", num_sims=SIMS, seed=SEED)
    return workdir, evaluation.evaluate(params, workdir, **QUIET)


def test_rows_keep_their_per_simulation_metrics(paired):
    _, results = paired
    for row in results["rows"]:
        sims = row["per_simulation"]
        assert set(sims) == set(stats.per_simulation_metrics())
        assert all(len(v) == SIMS for v in sims.values())
        for metric in ("discounted_coverage", "collisions", "near_collisions", "final_coverage"):
            assert np.mean(sims[metric]) == row[metric]  # the row's mean, to the bit


def test_the_paired_interval_is_a_bootstrap_of_the_differences(paired):
    """The same resampling as every interval: default_rng(seed).integers(0, S, (10000, S)),
    each resample picking whole pairs (the same world for both policies)."""
    _, results = paired
    hop0, lsap = results["rows"]
    assert hop0["paired_reference"] == "lsap" and hop0["paired_num_sims"] == SIMS
    assert not any("paired" in key for key in lsap)  # the reference itself
    picks = np.random.default_rng(SEED).integers(0, SIMS, (10_000, SIMS))
    for metric in ("discounted_coverage", "collisions", "final_coverage"):
        diff = np.subtract(hop0["per_simulation"][metric], lsap["per_simulation"][metric])
        assert hop0[f"{metric}_paired_diff"] == pytest.approx(np.mean(diff), abs=1e-12)
        direct = np.percentile(diff[picks].mean(axis=1), [2.5, 97.5])
        np.testing.assert_allclose(hop0[f"{metric}_paired_ci95"], direct, rtol=1e-12, atol=1e-12)
    per_100 = np.array(hop0["per_simulation"]["collisions"]) - lsap["per_simulation"]["collisions"]
    assert hop0["collisions_per_100_paired_diff"] == pytest.approx(np.mean(per_100) / 0.06)


def test_table_i_shows_c_t_and_the_paired_differences(paired):
    workdir, results = paired
    with open(os.path.join(workdir, "table.md")) as f:
        caption, _, head, _, hop0, lsap = f.read().splitlines()
    assert caption.startswith(f"N = 6, ρ = 1, {SIMS} simulations. Mean ± std")
    assert "| discounted coverage | c(T) | Δ vs lsap (discounted coverage) |" in head
    assert head.count("collisions") == 2  # collisions and its Δ; near (4R)
    # what a collision counts, and per 100 robots beside it; the paper's names beside ours
    assert "| collisions (pair-steps < 2R) | per 100 robots |" in head
    assert head.startswith("| policy | paper's name |") and hop0.startswith("| hop0 | 0-Hop |")
    row0 = results["rows"][0]
    assert f"| {row0['collisions'] / (row0['n_agents'] / 100):.2f} |" in hop0
    row = results["rows"][0]
    low, high = row["discounted_coverage_paired_ci95"]
    assert f"{row['discounted_coverage_paired_diff']:+.3f} [{low:+.3f}, {high:+.3f}]" in hop0
    assert f"| {row['final_coverage']:.3f} |" in hop0 and "| — |" in lsap


def test_rows_of_older_files_without_per_simulation_metrics_stay_readable(paired, tmp_path):
    workdir, _ = paired
    shutil.copytree(workdir, tmp_path, dirs_exist_ok=True)
    with open(tmp_path / "results.json") as f:
        results = json.load(f)
    results["config"].pop("reference")
    results["rows"] = [
        {k: v for k, v in row.items() if k != "per_simulation" and "paired" not in k}
        for row in results["rows"]
    ]
    (tmp_path / "results.json").write_text(json.dumps(results))
    params = tiny_params(policies="lsap", reference="lsap", num_sims=SIMS, seed=SEED)
    rows = evaluation.evaluate(params, str(tmp_path), **QUIET)["rows"]
    # the old hop0 row has no per-simulation metrics: no paired fields against lsap
    assert [r["policy"] for r in rows] == ["hop0", "lsap"]
    assert not any("paired" in key for row in rows for key in row)
    assert "per_simulation" not in rows[0] and "per_simulation" in rows[1]


def test_a_reference_outside_the_policies_is_refused_in_one_line():
    with pytest.raises(ValueError) as error:
        plans.make_plan(tiny_params(policies="hop0", reference="capt"))
    assert str(error.value) == (
        "reference='capt': must be one of policies='hop0', or '' for no paired differences"
    )


def test_a_reference_with_one_simulation_is_refused_before_any_work():
    """A paired interval of one world would be [d, d]: refused, with its way out."""
    with pytest.raises(
        ValueError, match=r"^reference='lsap': a paired difference's interval needs"
    ):
        plans.make_plan(tiny_params(policies="hop0,lsap", reference="lsap", num_sims=1))
    assert plans.make_plan(tiny_params(policies="hop0,lsap", reference="", num_sims=1))


def test_the_report_summary_sets_the_learned_policy_against_the_best_baseline(paired):
    from umpjax import paper_report

    _, results = paired
    hop0, lsap = results["rows"]
    learned = dict(lsap, policy="gnn_il", stage="il")  # the expert's numbers, as if learned
    line = paper_report.summary(dict(results, rows=[learned, hop0, lsap]), "gnn_il")
    fields = stats.paired_fields(learned, hop0, SEED)
    assert line.startswith("**Summary.** GNN (IL) (`gnn_il`) reaches a discounted coverage")
    assert "of 0-Hop (`hop0`), the best baseline after the LSAP expert" in line
    assert tables.format_paired(fields, "discounted_coverage", 3) in line
    assert f"over the same {SIMS} worlds" in line and "\n" not in line.rstrip("\n")


def test_the_delay_table_lists_a_policy_without_messages_once(paired):
    from umpjax import paper_report

    _, results = paired
    hop0, lsap = results["rows"]
    rows = [hop0, dict(hop0, comm_interval=0.2), lsap, dict(lsap, comm_interval=0.2)]
    rows[-1]["discounted_coverage"] += 0.01  # a policy that a delay changes
    table = paper_report.delay_table(dict(results, rows=rows))
    assert table.count("| hop0 |") == 1 and table.count("| lsap |") == 2
    assert "hop0: no messages, the same numbers at every interval" in table


def test_the_paper_table_ii_goes_beside_ours_in_the_paper_world_only(paired):
    _, results = paired
    row = dict(results["rows"][0], policy="gnn_td3", n_agents=20, collisions_per_100=0.5)
    assert tables.format_paper_table2(dict(results, rows=[row]), "gnn_td3") is None  # T = 10
    paper_world = dict(results, rows=[row], config={"world": dataclasses.asdict(WorldParams())})
    table = tables.format_paper_table2(paper_world, "gnn_td3")
    assert "| ρ \\ N | 20 |" in table and "| 1 | 0.50 / 0.20 |" in table

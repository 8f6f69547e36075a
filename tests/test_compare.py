"""`python -m umpjax.compare`: two rows of results.json files paired on the same worlds
(docs/design.md §14), refused where the worlds differ. Read from the shipped policy's
Table I evaluation; nothing is compiled."""

import json
import os
import re

import numpy as np
import pytest

from umpjax import compare
from umpjax.storage import pretrained

TABLE1 = os.path.join(pretrained.path("edge"), "evaluation", "table1.json")


@pytest.fixture
def table1(tmp_path):
    """A copy of the model card's Table I results, and a writer of altered copies."""
    with open(TABLE1) as f:
        results = json.load(f)

    def write(name, change=lambda results: None):
        altered = json.loads(json.dumps(results))
        change(altered)
        path = tmp_path / name
        path.write_text(json.dumps(altered))
        return str(path)

    return results, write


def test_the_paired_difference_of_two_files_is_a_bootstrap_of_the_per_world_differences(table1):
    results, write = table1
    a = compare.load_row(write("a.json") + ":gnn_apg")
    b = compare.load_row(write("b.json") + ":capt")
    paired = compare.compare(a, b)
    rows = {r["policy"]: r for r in results["rows"]}
    sims = 50
    picks = np.random.default_rng(results["config"]["seed"]).integers(0, sims, (10_000, sims))
    for metric in ("discounted_coverage", "collisions", "final_coverage"):
        diff = np.subtract(
            rows["gnn_apg"]["per_simulation"][metric], rows["capt"]["per_simulation"][metric]
        )
        assert paired[f"{metric}_paired_diff"] == pytest.approx(diff.mean(), abs=1e-12)
        direct = np.percentile(diff[picks].mean(axis=1), [2.5, 97.5])
        np.testing.assert_allclose(paired[f"{metric}_paired_ci95"], direct, atol=1e-12)
        # The evaluation's own paired fields (--config.reference=capt) say the same.
        assert paired[f"{metric}_paired_diff"] == rows["gnn_apg"][f"{metric}_paired_diff"]
    # The model card's headline: +0.055 [+0.046, +0.065] against CAPT.
    text = compare.lines(a, b, "shipped", "CAPT")
    assert text[0].startswith("shipped − CAPT, paired on 50 worlds (N = 100, ρ = 1)")
    assert "a − b +0.055 [+0.046, +0.065]" in text[1]


def _set(path, value):
    def change(results):
        target = results
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value

    return change


@pytest.mark.parametrize(
    "change, what",
    [
        (_set(("config", "seed"), 1), "evaluation seed 0 against 1"),
        (_set(("config", "world", "horizon"), 100), "world settings"),
        (lambda r: [row.update(density=2.0) for row in r["rows"]], "cell (N, ρ, layout"),
    ],
)
def test_rows_of_other_worlds_are_refused_naming_what_differs(table1, change, what):
    _, write = table1
    a = compare.load_row(write("a.json") + ":gnn_apg")
    b = compare.load_row(write("b.json", change) + ":gnn_il")
    with pytest.raises(ValueError, match="not the same worlds: " + what.replace("(", r"\(")):
        compare.compare(a, b)


def test_policies_that_observe_other_goals_are_paired_on_the_same_worlds(table1):
    """goal_sensing is what a learned policy observes, not where its worlds start."""
    _, write = table1
    a = compare.load_row(
        write("a.json", _set(("config", "world", "goal_sensing"), "free")) + ":gnn_apg"
    )
    b = compare.load_row(write("b.json") + ":capt")
    assert compare.compare(a, b)["paired_num_sims"] == 50


def test_a_missing_file_policy_or_name_is_one_line(table1):
    _, write = table1
    path = write("a.json")
    with pytest.raises(ValueError, match="expected PATH:POLICY"):
        compare.load_row(path)
    with pytest.raises(ValueError, match="no such results.json"):
        compare.load_row(path + "x:gnn_apg")
    with pytest.raises(ValueError, match="no row of policy 'gnn_td3'; it has capt, gnn_apg"):
        compare.load_row(path + ":gnn_td3")
    old = write("old.json", lambda r: [row.pop("per_simulation") for row in r["rows"]])
    with pytest.raises(ValueError, match="no per-simulation numbers"):
        compare.load_row(old + ":gnn_apg")


def _per_simulation(metric, value):
    def change(results):
        for row in results["rows"]:
            if row["policy"] == "gnn_apg":
                row["per_simulation"][metric] = value(row["per_simulation"][metric])

    return change


@pytest.mark.parametrize(
    "change, named",
    [
        (lambda r: r.pop("rows"), "damaged, no field 'rows' (a list)"),
        (lambda r: r.pop("config"), "damaged, no field 'config' (an object)"),
        (lambda r: r["config"].pop("world"), "damaged, no field config.world (an object)"),
        (
            _per_simulation("collisions", lambda v: v[:7]),
            "row 5 field per_simulation.collisions holds 7 values, not num_sims=50",
        ),
        (
            _per_simulation("near_collisions", lambda v: []),
            "row 5 field per_simulation.near_collisions holds 0 values, not num_sims=50",
        ),
        (
            _per_simulation("final_coverage", lambda v: [str(x) for x in v]),
            "row 5 field per_simulation.final_coverage[0] is '",
        ),
        (
            _per_simulation("discounted_coverage", lambda v: [*v[:3], float("nan"), *v[4:]]),
            "row 5 field per_simulation.discounted_coverage[3] is nan, not a finite number",
        ),
        (
            _per_simulation("collisions", lambda v: [float("inf"), *v[1:]]),
            "row 5 field per_simulation.collisions[0] is inf, not a finite number",
        ),
        (_per_simulation("collisions", lambda v: None), "collisions is None, not a list"),
        (lambda r: r["rows"][5]["per_simulation"].pop("collisions"), "row 5 has no field"),
    ],
)
def test_a_file_compare_cannot_pair_is_one_line_naming_the_file_and_the_field(
    table1, change, named
):
    _, write = table1
    path = write("bad.json", change)
    with pytest.raises(ValueError) as error:
        compare.load_row(path + ":gnn_apg")
    assert str(error.value).startswith(f"{path}: ") and named in str(error.value)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    "text, named",
    [
        ("", "damaged, an empty file"),
        ('{"rows": [{"policy": "gnn', "damaged, not JSON (Unterminated string"),
        ("[1, 2]", "damaged, a JSON list, not the object of rows and config"),
    ],
)
def test_an_empty_half_written_or_list_file_is_one_line_naming_it(tmp_path, text, named):
    path = tmp_path / "results.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=f"^{path}: {re.escape(named)}"):
        compare.load_row(f"{path}:gnn_apg")


def test_the_same_row_on_both_sides_is_refused_and_equal_numbers_are_said(table1):
    _, write = table1
    path = write("a.json")
    with pytest.raises(ValueError, match=r"^a and b are the same row \(gnn_apg, the same"):
        compare.compare(compare.load_row(path + ":gnn_apg"), compare.load_row(path + ":gnn_apg"))
    copy = write("copy.json", lambda r: r["rows"].reverse())  # another file, the same row
    with pytest.raises(ValueError, match="the same row"):
        compare.compare(compare.load_row(path + ":gnn_apg"), compare.load_row(copy + ":gnn_apg"))

    def twin(results):  # capt's row, its numbers gnn_apg's
        rows = {r["policy"]: r for r in results["rows"]}
        rows["capt"]["per_simulation"] = rows["gnn_apg"]["per_simulation"]

    twins = write("twins.json", twin)
    text = compare.lines(
        compare.load_row(twins + ":gnn_apg"), compare.load_row(twins + ":capt"), "a", "b"
    )
    assert text[1] == "  note: both rows hold the same numbers on every world: a − b is 0"
    assert "a − b +0.000 [+0.000, +0.000]" in text[2]


def test_one_world_a_side_is_refused_an_interval_needs_two(table1):
    def one_world(results):
        results["config"]["num_sims"] = 1
        for row in results["rows"]:
            row["num_sims"] = 1
            row["per_simulation"] = {m: v[:1] for m, v in row["per_simulation"].items()}

    one = table1[1]("one.json", one_world)
    with pytest.raises(ValueError, match=r"^paired on 1 world: a mean difference's interval"):
        compare.compare(compare.load_row(one + ":gnn_apg"), compare.load_row(one + ":capt"))

"""`python -m umpjax.compare`: two rows of results.json files paired on the same worlds
(docs/design.md §14), refused where the worlds differ. Read from the shipped policy's
Table I evaluation; nothing is compiled."""

import json
import os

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


def test_a_missing_file_policy_or_name_is_one_line(table1):
    _, write = table1
    path = write("a.json")
    with pytest.raises(ValueError, match="expected PATH:POLICY"):
        compare.load_row(path)
    with pytest.raises(ValueError, match="no such results.json"):
        compare.load_row(path + "x:gnn_apg")
    with pytest.raises(ValueError, match="no row of policy 'gnn_rl'; it has capt, gnn_apg"):
        compare.load_row(path + ":gnn_rl")
    old = write("old.json", lambda r: [row.pop("per_simulation") for row in r["rows"]])
    with pytest.raises(ValueError, match="no per-simulation numbers"):
        compare.load_row(old + ":gnn_apg")

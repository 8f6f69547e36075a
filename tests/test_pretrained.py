"""The shipped policies (pretrained/*): they load without training and evaluate, each
model card quotes its stored Table I, and pretrained/edge reproduces the Table I worlds
of its model card."""

import json
import os

import jax
import numpy as np
import pytest

from umpjax.evaluation import evaluation
from umpjax.evaluation.params import EvalParams
from umpjax.learning import trained
from umpjax.policies.rollout import rollout_batch, summarize
from umpjax.reporting import stats, tables
from umpjax.sim.world import WorldParams
from umpjax.storage import checkpoints, pretrained

SHIPPED = os.path.join(os.path.dirname(__file__), os.pardir, "pretrained", "cpu")


def test_shipped_policy_loads_and_covers_goals_at_another_team_size():
    assert checkpoints.trained_stages(SHIPPED) == ["il", "apg"]
    world = WorldParams(n_agents=20, density=1.0, horizon=60)
    policy = trained.load_policy(SHIPPED)  # the latest stage: APG
    traj = jax.jit(lambda keys: rollout_batch(policy, keys, world))(
        jax.random.split(jax.random.PRNGKey(0), 4)
    )
    scores = summarize(traj, world)
    # A trained policy covers goals that its random start did not (c(0) is chance).
    assert np.all(np.asarray(traj.coverage[:, -1]) > np.asarray(traj.coverage[:, 0]))
    assert np.all(np.isfinite(np.asarray(scores["discounted_coverage"])))
    _, _, record = trained.load_actor_params(SHIPPED, "apg")
    assert record["epoch"] == 200


def test_edge_policy_reproduces_its_table1_worlds(tmp_path):
    """pretrained/edge, evaluated as its model card says, scores the first worlds of Table I
    as the card's stored evaluation does (a 4-simulation program, not the 50-simulation one:
    equal to float tolerance, not bitwise)."""
    shipped = pretrained.path("edge")
    with open(os.path.join(shipped, "evaluation", "table1.json")) as f:
        card = {row["policy"]: row for row in json.load(f)["rows"]}["gnn_apg"]
    per_sim = card["per_simulation"]["discounted_coverage"]
    assert card["num_sims"] == 50 and len(per_sim) == 50
    assert np.isclose(np.mean(per_sim), card["discounted_coverage"], atol=1e-6)

    params = EvalParams.from_config(
        dict(policies="gnn_apg", checkpoint=shipped, num_sims=4, gif=False)
    )
    rows = evaluation.evaluate(params, str(tmp_path), log=lambda *a: None)["rows"]
    got = rows[0]["per_simulation"]
    # The rollouts are chaotic: another batch shape rounds differently, and a world's
    # trajectory drifts by ~1e-4 of coverage (the spread over worlds is 0.023).
    np.testing.assert_allclose(got["discounted_coverage"], per_sim[:4], atol=1e-3)
    np.testing.assert_allclose(got["collisions"], card["per_simulation"]["collisions"][:4], atol=1)


ROOT = os.path.join(os.path.dirname(__file__), os.pardir)


@pytest.mark.parametrize("name", pretrained.names())
def test_each_shipped_policy_has_a_model_card_quoting_its_stored_table1(name):
    """Its folder holds the stages its config trains; its card, linked from the README's
    model zoo, quotes the stored Table I row of its latest stage and that stage's paired
    gain over the IL policy it fine-tunes."""
    shipped = pretrained.path(name)
    stages = checkpoints.trained_stages(shipped)
    assert checkpoints.read_config(shipped).stages.split(",") == stages
    with open(os.path.join(ROOT, "README.md")) as f:
        assert f"](pretrained/{name}/README.md)" in f.read()
    with open(os.path.join(shipped, "README.md")) as f:
        card = f.read()
    path = os.path.join(shipped, "evaluation", "table1.json")
    if not os.path.exists(path):  # pretrained/cpu's card predates the stored evaluations
        return
    with open(path) as f:
        results = json.load(f)
    rows = {row["policy"]: row for row in results["rows"]}
    row = rows[f"gnn_{stages[-1]}"]
    assert row["num_sims"] == 50 and row["n_agents"] == 100 and row["density"] == 1.0
    assert f"**{row['discounted_coverage']:.3f}" in card
    paired = stats.paired_fields(row, rows["gnn_il"], results["config"]["seed"])
    gain = tables.format_paired(paired, "discounted_coverage", 3)
    assert gain in card


@pytest.mark.parametrize("name", ["edge", "free"])
def test_make_paper_on_the_shipped_policy_runs_every_axis_to_the_end(tmp_path, name):
    """`make paper WORKDIR=pretrained/<name>`, shrunk: Table I, the grid, the start layouts
    and the communication delay all run with the shipped network's options (the edge
    shift takes a delay too; `free`: free-goal sensing and the shield), into `out`, the
    shipped folder untouched."""
    from umpjax import paper_report

    workdir = pretrained.path(name)
    before = sorted(os.listdir(workdir))
    small = dict(horizon=8, gif=False)
    path = paper_report.write_report(
        workdir,
        num_sims=2,
        log=lambda *a: None,
        out=str(tmp_path / "paper"),
        table1_overrides=dict(small, n_agents="6", density="1"),
        grid_overrides=dict(small, n_agents="6,8", density="1"),
        scenarios_overrides=dict(scenario="uniform"),
        delay_overrides=dict(comm_interval="0,0.2"),
    )
    with open(path) as f:
        text = f.read()
    for section in ("Table I", "Table II", "Start layouts", "Communication delay"):
        assert section in text, section
    assert os.path.exists(tmp_path / "paper" / "delay" / "delay.png")
    assert os.path.exists(tmp_path / "paper" / "grid" / "delta_vs_capt.png")
    assert sorted(os.listdir(workdir)) == before

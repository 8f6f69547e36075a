"""The training loop: IL then RL in one workdir, checkpoints, resume, restore as a policy."""

import csv
import os

import jax
import numpy as np
import pytest

from tiny_configs import tiny_config
from umpjax import checkpoints
from umpjax.rollout import rollout_batch, summarize
from umpjax.training import stage_key, train_and_evaluate, world_from_config


def _csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def il_rl_run(tmp_path_factory):
    workdir = str(tmp_path_factory.mktemp("il_rl"))
    config = tiny_config()
    train_and_evaluate(config, workdir)
    return config, workdir


@pytest.mark.slow
def test_il_then_rl_in_one_workdir(il_rl_run):
    config, workdir = il_rl_run
    for stage, epochs in (("il", config.il.epochs), ("rl", config.rl.epochs)):
        rows = _csv(os.path.join(workdir, "logs", f"{stage}.csv"))
        assert [int(r["epoch"]) for r in rows] == list(range(1, epochs + 1))
        assert os.path.exists(os.path.join(workdir, f"training_{stage}.png"))
        assert os.listdir(os.path.join(workdir, "logs", stage)), "no TensorBoard events"
    assert checkpoints.latest_stage(workdir) == "rl"
    rl_rows = _csv(os.path.join(workdir, "logs", "rl.csv"))
    assert {"critic_loss", "actor_loss", "q", "reward", "discounted_coverage",
            "collisions"} <= set(rl_rows[0])


@pytest.mark.slow
def test_rl_starts_from_the_final_il_actor(il_rl_run):
    config, workdir = il_rl_run
    _, _, il_record = checkpoints.load_actor_params(workdir, "il")
    assert il_record["epoch"] == config.il.epochs
    # The actor is frozen during RL's first epoch, and both stages score on the same
    # held-out seeds: RL's first evaluation is IL's last one, number for number.
    il_last = _csv(os.path.join(workdir, "logs", "il.csv"))[-1]
    rl_first = _csv(os.path.join(workdir, "logs", "rl.csv"))[0]
    for name in ("discounted_coverage", "collisions", "near_collisions"):
        assert il_last[name] == rl_first[name], name


@pytest.mark.slow
def test_checkpoint_restores_as_a_policy_for_another_team_size(il_rl_run):
    config, workdir = il_rl_run
    world = world_from_config(config).replace(n_agents=9)
    for stage in ("il", None):  # None: the latest stage, here RL
        policy = checkpoints.load_policy(workdir, world, stage=stage)
        scores = summarize(
            rollout_batch(policy, jax.random.split(jax.random.PRNGKey(0), 2), world), world)
        assert scores["discounted_coverage"].shape == (2,)
        assert np.all((scores["discounted_coverage"] >= 0)
                      & (scores["discounted_coverage"] <= 1))


@pytest.mark.slow
def test_resumed_run_equals_uninterrupted_run(il_rl_run, tmp_path):
    config, workdir = il_rl_run
    # Interrupted after the first IL epoch: stop, then start again with the same workdir.
    first = config.copy_and_resolve_references()
    # (Averaging starts at epoch 1 in both, so epoch 1 leaves the same state.)
    first.stages, first.il.epochs, first.il.average_epochs = "il", 1, 1
    assert config.il.average_epochs == config.il.epochs
    train_and_evaluate(first, str(tmp_path))
    again = config.copy_and_resolve_references()
    again.stages = "il"
    train_and_evaluate(again, str(tmp_path))
    assert _csv(os.path.join(tmp_path, "logs", "il.csv")) == \
        _csv(os.path.join(workdir, "logs", "il.csv"))
    _, resumed, _ = checkpoints.load_actor_params(str(tmp_path), "il")
    _, straight, _ = checkpoints.load_actor_params(workdir, "il")
    jax.tree.map(np.testing.assert_array_equal, resumed, straight)


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json"):
        checkpoints.load_policy(str(tmp_path), world_from_config(tiny_config()))


def test_checkpoint_of_another_network_is_a_clear_error(tmp_path):
    from umpjax.imitation import make_imitation

    config = tiny_config()
    learner = make_imitation(config, world_from_config(config))
    checkpoints.save(checkpoints.manager(str(tmp_path), "il"), 1,
                     learner.init(jax.random.PRNGKey(0)), {"epoch": 1, "history": []})
    config.network.num_layers = 2  # config.json now describes a network with another layer
    checkpoints.write_config(str(tmp_path), config)
    with pytest.raises(ValueError, match=r"il/1: its state does not fit .*layer_1"):
        checkpoints.load_actor_params(str(tmp_path), "il")


def test_unknown_stage_is_a_clear_error(tmp_path):
    config = tiny_config()
    config.stages = "il,ppo"
    with pytest.raises(ValueError, match="ppo"):
        train_and_evaluate(config, str(tmp_path))


@pytest.mark.slow
def test_report_regenerates_tables_and_figures_from_the_workdir(il_rl_run):
    from umpjax import report

    config, workdir = il_rl_run
    small = dict(horizon=config.world.horizon, gif=False)
    path = report.write_report(
        workdir, num_sims=2, log=lambda *a: None,
        table1_overrides=dict(small, n_agents="6", density="1"),
        grid_overrides=dict(small, n_agents="6,8", density="0.5,1"))
    paper = os.path.dirname(path)
    with open(path) as f:
        text = f.read()
    for section in ("Table I", "Table II", "Discounted coverage", "Training"):
        assert section in text, section
    for policy in ("lsap", "capt", "gnn_il", "gnn_rl", "hop0", "hop1"):
        assert f"| {policy} |" in text, policy
    for figure in ("table1/coverage.png", "grid/coverage_heatmap.png",
                   "grid/coverage_by_n.png", "grid/coverage_by_density.png",
                   "training_il.png", "training_rl.png"):
        assert os.path.exists(os.path.join(paper, figure)), figure
        assert figure in text, figure
    rows = _csv(os.path.join(paper, "grid", "table2.csv"))
    assert len(rows) == 2  # one row per density, for the one learned policy


def test_every_stage_starts_from_its_own_key():
    keys = [np.asarray(stage_key(0, stage)) for stage in checkpoints.STAGES]
    assert len({k.tobytes() for k in keys}) == len(checkpoints.STAGES)
    # and the seed still decides them
    assert not np.array_equal(np.asarray(stage_key(1, "il")), np.asarray(stage_key(0, "il")))


@pytest.mark.slow
def test_exported_workdir_loads_evaluates_and_reports_like_the_training_one(il_rl_run,
                                                                             tmp_path):
    from umpjax import report

    config, workdir = il_rl_run
    out = str(tmp_path / "shipped")
    assert checkpoints.export_policies(workdir, out) == ["il", "rl"]
    assert not os.path.exists(os.path.join(out, "checkpoints"))  # no buffers, no optimizers
    for stage in ("il", "rl"):
        _, exported, record = checkpoints.load_actor_params(out, stage)
        _, trained, trained_record = checkpoints.load_actor_params(workdir, stage)
        jax.tree.map(np.testing.assert_array_equal, exported, trained)
        assert record == trained_record
    assert checkpoints.latest_stage(out) == "rl"
    before = sorted(os.walk(out))
    small = dict(horizon=config.world.horizon, gif=False)
    paper = str(tmp_path / "paper")
    report.write_report(out, num_sims=2, log=lambda *a: None,
                        table1_overrides=dict(small, n_agents="6", density="1"),
                        grid_overrides=dict(small, n_agents="6,8", density="0.5,1"), out=paper)
    assert os.path.exists(os.path.join(paper, "report.md"))
    assert sorted(os.walk(out)) == before  # the shipped folder is not modified
    with pytest.raises(FileExistsError, match="exists"):
        checkpoints.export_policies(workdir, out)

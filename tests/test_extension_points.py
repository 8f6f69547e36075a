"""Each extension point is one registration (docs/design.md §2): a training stage, a
baseline, a start layout and a metric, each defined and registered here, in this file
alone, are trained and evaluated by the package's own loop, evaluation, tables,
command-line checks and --help.

A stage in the package is one folder, umpjax/learning/<stage>/, laid out as this file's
stage: its params (`params.py`, here `ToyParams`), its learner (`learner.py`, here
`make_toy`) and one registration line (`__init__.py`, here in the `registered` fixture)."""

import dataclasses
import json
import os
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import pytest

from tiny_configs import tiny_config
from umpjax import confighelp, training
from umpjax.evaluation import evaluation
from umpjax.evaluation.params import EvalParams
from umpjax.learning import hparams, stages
from umpjax.policies import policy_names
from umpjax.policies.policies import Policy
from umpjax.runtime.config import COUNT, field
from umpjax.sim import layouts, metrics, world
from umpjax.storage import checkpoints


# ------------------------------------------------------------------ a stage, in one module
@dataclasses.dataclass(frozen=True)
class ToyParams(stages.StageParams):
    """A stage that keeps the actor it starts with: all a stage needs, and nothing else."""

    name = "toy"
    epochs: int = field(2, COUNT, "epochs of doing nothing")


class ToyState(NamedTuple):
    policy_params: Any
    epoch: jax.Array


def make_toy(params: hparams.TrainingParams) -> stages.Learner:
    world_params = params.world
    actor = params.network.actor(world_params.max_speed, world_params.horizon)

    def init(key, actor_params=None):
        if actor_params is None:  # zero weights: the actor stays where it is
            shapes = stages.abstract_actor_params(actor, world_params)
            actor_params = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
        return ToyState(jax.tree.map(jnp.copy, actor_params), jnp.array(0, jnp.int32))

    def epoch(state, _):
        return state._replace(epoch=state.epoch + 1), {"loss": 1.0 / (state.epoch + 1)}

    return stages.Learner(actor, init, stages.chunk(epoch), params.blocks["toy"].epochs)


# ---------------------------------------------------- a baseline and a start layout, likewise
def stay(params: world.WorldParams) -> Policy:
    """Every robot stays where it starts."""
    return Policy(
        lambda state, sensing: (),
        lambda carry, state, sensing, key: (carry, jnp.zeros_like(state.positions), {}),
    )


def corner(key, params: world.WorldParams, width, goals: bool):
    """Robots in the lower left quarter of the square, goals anywhere."""
    side = width if goals else width / 2
    return jax.random.uniform(key, (params.n_agents, 128, 2), maxval=side)


def reach(scene: metrics.Scene):
    """How far from the origin the farthest robot is (m)."""
    return jnp.max(jnp.linalg.norm(scene.positions, axis=-1))


@pytest.fixture
def registered(restored_registries):
    """The toy stage, baseline, layout and metric registered for one test, then gone."""
    stages.register(stages.StageSpec("toy", ToyParams, make_toy, None, "GNN (toy)"))
    policy_names.register_baseline("stay", policy_names.Baseline(stay, "Stay", delay_free=True))
    layouts.register_layout("corner", layouts.Layout(corner, region=(0.25, 1.0)))
    metrics.register_metric(
        "reach",
        metrics.Metric("reach", reach, lambda steps, p: jnp.max(steps, -1), "reach (m)", 2, True),
    )


def test_a_registered_stage_baseline_layout_and_metric_train_and_evaluate(registered, tmp_path):
    config = tiny_config()
    config.stages = "toy"
    config.toy = ml_collections.ConfigDict(ToyParams().to_config_dict())
    workdir = str(tmp_path / "train")
    training.train_and_evaluate(config, workdir)
    assert checkpoints.trained_stages(workdir) == ["toy"]

    params = EvalParams.from_config(
        dict(
            policies="stay,gnn_toy",
            checkpoint=workdir,
            n_agents="6",
            scenario="corner",
            horizon=config.world.horizon,
            num_sims=2,
            gif=False,
        )
    )
    evaluation.evaluate(params, str(tmp_path / "eval"), log=lambda *a: None)
    with open(tmp_path / "eval" / "results.json") as f:
        results = json.load(f)
    rows = {r["policy"]: r for r in results["rows"]}
    assert {(r["policy"], r["scenario"]) for r in rows.values()} == {
        ("stay", "corner"),
        ("gnn_toy", "corner"),
    }
    assert results["config"]["stages"] == {"gnn_toy": "toy"}
    # zero weights and staying put are one policy: on the same worlds, the same numbers
    assert rows["stay"]["discounted_coverage"] == rows["gnn_toy"]["discounted_coverage"]
    assert rows["stay"]["discounted_coverage_std"] > 0  # two different corner worlds
    assert policy_names.paper_label("gnn_toy") == "GNN (toy)"
    assert os.path.exists(os.path.join(workdir, "training_toy.png"))
    # the metric: in the rows, their simulations and the table
    assert rows["stay"]["reach"] > 0 and len(rows["stay"]["per_simulation"]["reach"]) == 2
    with open(tmp_path / "eval" / "table.md") as f:
        assert "| reach (m) |" in f.read()


def test_registrations_are_checked_and_the_lists_derive_from_them(registered):
    assert "toy" in hparams.parse_stages("il,toy")
    config = tiny_config()
    config.toy = ml_collections.ConfigDict(ToyParams().to_config_dict())
    rows = {
        name: (allowed, meaning) for name, _, allowed, meaning in confighelp.training_fields(config)
    }
    assert rows["toy.epochs"] == ("an integer >= 1", "epochs of doing nothing")
    assert "stay" in policy_names.unknown("nope") and "gnn_toy" in policy_names.unknown("nope")
    assert "corner" in layouts.layouts_allowed()
    # the corner's region is a quarter of the square: a quarter of the uniform density fits
    uniform = world.WorldParams(n_agents=20, density=6.0)
    with pytest.raises(ValueError, match="in the scenario 'corner'"):
        uniform.replace(scenario="corner")
    with pytest.raises(ValueError, match="stage 'toy': registered already"):
        stages.register(stages.StageSpec("toy", ToyParams, make_toy, None, "GNN (toy)"))
    # a stage may register before the stage it starts from (imports in any order), but a
    # run of it needs that stage registered
    stages.register(stages.StageSpec("late", ToyParams, make_toy, "nothing", "late"))
    with pytest.raises(ValueError, match="starts from 'nothing', which is not registered"):
        hparams.parse_stages("late")
    with pytest.raises(ValueError, match="must come before it in the pipeline"):
        stages.register(stages.StageSpec("early", ToyParams, make_toy, "toy", "early", 5))


def test_each_built_in_stage_is_one_folder_of_its_params_and_its_learner():
    root = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "umpjax")
    for name, spec in stages.REGISTRY.items():
        folder = os.path.dirname(spec.make.__code__.co_filename)
        assert os.path.relpath(folder, root).startswith("learning" + os.sep), name
        modules = sorted(f for f in os.listdir(folder) if f.endswith(".py"))
        assert modules == ["__init__.py", "learner.py", "params.py"], (name, modules)
        assert spec.params.__module__.endswith(".params") and spec.params.name == name

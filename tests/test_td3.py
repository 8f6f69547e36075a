"""TD3 fine-tuning (§III-C, §IV-B): schedule, the clipped double-Q target, collection (the
reward of eq. 17 is specified with the metrics, tests/test_rollout.py)."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from oracles import lsap_expert_action
from tiny_configs import tiny_config
from umpjax.configs import il_rl
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.imitation.learner import make_imitation
from umpjax.learning.td3 import learner as td3
from umpjax.training import world_from_config


@pytest.mark.parametrize(
    "epoch, actor_lr, critic_lr",
    [(0, 0.0, 1e-4), (99, 0.0, 1e-4), (125, 5e-6, 7.5e-5), (150, 1e-5, 5e-5), (400, 1e-5, 5e-5)],
)
def test_paper_learning_rate_schedule(epoch, actor_lr, critic_lr):
    block = il_rl.get_config().td3
    got_actor, got_critic = td3.learning_rates(epoch, block)
    np.testing.assert_allclose(
        [got_actor, got_critic], [actor_lr, critic_lr], rtol=1e-5, atol=1e-12
    )


def test_target_is_the_minimum_of_the_twin_targets_with_clipped_noise():
    block = types.SimpleNamespace(gamma=0.9, target_noise=100.0, target_noise_clip=0.25)
    nodes = 64
    actor = types.SimpleNamespace(apply=lambda params, graph: jnp.zeros((nodes, 2)))
    seen = {}

    def critic_apply(params, graph, action):
        seen["action"] = action
        return jnp.stack([action[:, 0], action[:, 1]])  # Q'_1, Q'_2 read the two components

    critic = types.SimpleNamespace(apply=critic_apply)
    reward = jnp.arange(nodes, dtype=jnp.float32)
    y = td3.td3_target(
        critic, None, None, actor, None, reward, jax.random.PRNGKey(0), block, max_speed=1e6
    )
    noise = seen["action"]
    # σ = 100 ≫ c: every smoothing-noise component is clipped to exactly ±c.
    np.testing.assert_allclose(np.abs(noise), 0.25, rtol=1e-6)
    np.testing.assert_allclose(y, reward + 0.9 * jnp.minimum(noise[:, 0], noise[:, 1]), rtol=1e-6)


@pytest.fixture(scope="module")
def learner_and_state():
    config = tiny_config()
    params = TrainingParams.from_config(config)
    il_state = make_imitation(params).init(jax.random.PRNGKey(0))
    learner = td3.make_td3(params)
    return learner, learner.init(jax.random.PRNGKey(1), il_state.actor.params)


def test_actor_is_frozen_while_its_learning_rate_is_zero(learner_and_state):
    learner, state = learner_and_state
    before = jax.tree.map(np.array, (state.actor.params, state.critic.params))
    state, m = learner.train_chunk(state, 1)  # epoch 0: actor lr 0
    assert float(m["actor_lr"][0]) == 0.0
    jax.tree.map(np.testing.assert_array_equal, before[0], state.actor.params)
    moved = jax.tree.map(lambda a, b: np.any(a != np.asarray(b)), before[1], state.critic.params)
    assert any(jax.tree.leaves(moved)), "the critic did not learn"
    actor_after_frozen = jax.tree.map(np.array, state.actor.params)
    state, m = learner.train_chunk(state, 1)  # epoch 1: ramp done, actor lr > 0
    assert float(m["actor_lr"][0]) > 0.0
    moved = jax.tree.map(
        lambda a, b: np.any(a != np.asarray(b)), actor_after_frozen, state.actor.params
    )
    assert any(jax.tree.leaves(moved)), "the actor did not move once its lr was positive"
    assert np.isfinite(float(m["critic_loss"][0])) and np.isfinite(float(m["q"][0]))


def test_transitions_record_the_lsap_expert_action_at_each_state():
    config = tiny_config()
    world = world_from_config(config)
    params = TrainingParams.from_config(config)
    learner = td3.make_td3(params)
    actor_params = make_imitation(params).init(jax.random.PRNGKey(0)).actor.params
    transitions = jax.jit(lambda p, k: td3.collect(learner.actor, p, k, world, config.td3))(
        actor_params, jax.random.PRNGKey(3)
    )
    transitions = jax.tree.map(np.asarray, transitions)
    assert transitions.expert_action.shape == (
        config.td3.trajectories * world.horizon,
        world.n_agents,
        2,
    )
    for x, g, u in zip(transitions.positions, transitions.goals, transitions.expert_action):
        np.testing.assert_allclose(
            u, lsap_expert_action(x, g, world.max_speed, world.dt), atol=1e-5
        )


def test_actor_objective_is_td3_or_td3_plus_bc():
    nodes = 5
    critic = types.SimpleNamespace(
        apply=lambda params, graph, action: jnp.stack([params * action[:, 0], -action[:, 0]])
    )  # Q_1 = c·u_x; Q_2 must be ignored
    actor = types.SimpleNamespace(apply=lambda params, graph: jnp.tile(params, (nodes, 1)))
    expert = jnp.tile(jnp.array([0.2, -0.1]), (nodes, 1))
    u = jnp.array([0.4, 0.3])
    loss, bc = td3.actor_objective(actor, critic, u, 2.0, None, expert, 0.0, max_speed=0.5)
    np.testing.assert_allclose(loss, -2.0 * 0.4, rtol=1e-6)  # plain TD3: −mean Q_1
    np.testing.assert_allclose(bc, (0.2**2 + 0.4**2) / 0.25, rtol=1e-5)
    loss, _ = td3.actor_objective(actor, critic, u, 2.0, None, expert, 3.0, max_speed=0.5)
    np.testing.assert_allclose(loss, -1.0 + 3.0 * bc, rtol=1e-5)  # Q/mean|Q| + w·bc
    # The normalized Q term has a bounded pull: a large bc_weight lands on the expert.
    step = jax.jit(
        jax.grad(
            lambda p: td3.actor_objective(
                actor, critic, p, 2.0, None, expert, 100.0, max_speed=0.5
            )[0]
        )
    )
    for _ in range(500):
        u = u - 1e-4 * step(u)
    # Stationary: −1/u_x + 100·2(u_x − 0.2)/0.25 = 0.
    u_x = (0.2 + np.sqrt(0.2**2 + 4 * 0.25 / 200.0)) / 2
    np.testing.assert_allclose(u, [u_x, -0.1], atol=1e-4)


def test_an_old_workdir_that_calls_the_stage_rl_is_read_as_td3(tmp_path):
    """A workdir of an earlier version (an `rl` block, stages 'il,rl', checkpoints/rl,
    policies/rl) loads, lists and exports its TD3 policy through the one alias,
    `policy_names.RENAMED`; a results row `gnn_rl` reads as `gnn_td3`."""
    import json
    import os
    import shutil

    from umpjax import training
    from umpjax.evaluation.params import parse_policies
    from umpjax.learning import trained
    from umpjax.storage import checkpoints

    config = tiny_config()
    config.stages = "il,td3"
    new = str(tmp_path / "new")
    training.train_and_evaluate(config, new)
    old = str(tmp_path / "old")
    shutil.copytree(new, old)
    with open(os.path.join(old, "config.json")) as f:
        written = json.load(f)
    written["rl"], written["stages"] = written.pop("td3"), "il,rl"
    with open(os.path.join(old, "config.json"), "w") as f:
        json.dump(written, f)
    for path in ("checkpoints/{}", "logs/{}.csv", "training_{}.png"):
        os.rename(os.path.join(old, path.format("td3")), os.path.join(old, path.format("rl")))

    assert checkpoints.trained_stages(old) == ["il", "td3"]
    assert checkpoints.read_config(old).stages == "il,td3"
    _, old_params, old_record = trained.load_actor_params(old, "td3")
    _, new_params, _ = trained.load_actor_params(new, "td3")
    jax.tree.map(np.testing.assert_array_equal, old_params, new_params)
    assert old_record["epoch"] == config.td3.epochs

    exported = str(tmp_path / "exported")
    assert trained.export_policies(old, exported) == ["il", "td3"]
    for path in ("logs/td3.csv", "training_td3.png"):
        assert os.path.isfile(os.path.join(exported, path)), path
    os.rename(os.path.join(exported, "policies", "td3"), os.path.join(exported, "policies", "rl"))
    _, from_export, _ = trained.load_actor_params(exported)
    jax.tree.map(np.testing.assert_array_equal, from_export, new_params)
    assert parse_policies("gnn_rl,lsap") == ("gnn_td3", "lsap")

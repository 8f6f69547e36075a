"""Imitation learning (§III-B): the expert schedule, the loss of eq. 16, a compiled chunk."""

import contextlib

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from oracles import lsap_expert_action
from tiny_configs import tiny_config
from umpjax.learning import buffer
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.imitation.learner import (
    Sample,
    collect,
    drop_velocity,
    expert_probability,
    imitation_loss,
    make_imitation,
)
from umpjax.training import world_from_config


@pytest.fixture(scope="module")
def setup():
    config = tiny_config()
    world = world_from_config(config)
    return config, world, make_imitation(TrainingParams.from_config(config))


def test_expert_probability_follows_the_authors_schedule(setup):
    config = setup[0]
    for epoch in (0, 1, 50, 160):
        assert np.isclose(expert_probability(epoch, config.il), 0.5 * 0.99**epoch)


def test_collected_states_are_labelled_with_the_expert_action(setup):
    config, world, learner = setup
    state = learner.init(jax.random.PRNGKey(0))
    samples = collect(learner.actor, state.actor.params, jax.random.PRNGKey(1), 1.0, world, 2)
    chex.assert_shape(samples.positions, (2 * world.horizon, world.n_agents, 2))
    # Driven by the expert (β = 1): each next state is this state moved by the label.
    positions = samples.positions.reshape(2, world.horizon, world.n_agents, 2)
    labels = samples.expert_action.reshape(2, world.horizon, world.n_agents, 2)
    np.testing.assert_allclose(
        positions[:, 1:], positions[:, :-1] + world.dt * labels[:, :-1], atol=1e-5
    )
    speeds = np.linalg.norm(labels, axis=-1)
    assert speeds.max() <= world.max_speed + 1e-5


def test_collecting_in_groups_gives_the_same_states(setup):
    config, world, learner = setup
    state = learner.init(jax.random.PRNGKey(0))
    # β = 0.5: some trajectories driven by the expert, some by the policy.
    whole, grouped = (
        collect(
            learner.actor,
            state.actor.params,
            jax.random.PRNGKey(1),
            0.5,
            world,
            4,
            action_noise=0.1,
            group=group,
        )
        for group in (0, 2)
    )
    # The same numbers, computed by two differently shaped programs (a batch of 4, two of
    # 2): XLA's CPU code for another batch shape may round differently (one float32 ulp in
    # a few of the values on some machines), so equal up to float32 rounding, not bitwise.
    chex.assert_trees_all_close(whole, grouped, rtol=1e-5, atol=1e-6)


def test_a_group_that_does_not_divide_the_trajectories_is_a_clear_error(setup):
    config, world, _ = setup
    config = config.copy_and_resolve_references()
    config.il.rollout_group = 3
    with pytest.raises(ValueError, match="il.rollout_group=3.*il.trajectories=2"):
        make_imitation(TrainingParams.from_config(config))


def test_action_noise_perturbs_the_applied_action_not_the_label(setup):
    config, world, learner = setup
    state = learner.init(jax.random.PRNGKey(0))
    samples = collect(
        learner.actor, state.actor.params, jax.random.PRNGKey(1), 1.0, world, 2, action_noise=0.2
    )
    velocity = np.asarray(samples.velocity).reshape(2, world.horizon, world.n_agents, 2)
    labels = np.asarray(samples.expert_action).reshape(2, world.horizon, world.n_agents, 2)
    applied = velocity[:, 1:]  # the observed velocity is the last applied action
    assert np.all(np.linalg.norm(applied, axis=-1) <= world.max_speed + 1e-5)
    assert np.mean(np.linalg.norm(applied - labels[:, :-1], axis=-1)) > 0.05
    # The label is still the expert's clean action at the (noisily reached) state.
    for x, g, u in zip(
        np.asarray(samples.positions), np.asarray(samples.goals), np.asarray(samples.expert_action)
    ):
        np.testing.assert_allclose(
            u, lsap_expert_action(x, g, world.max_speed, world.dt), atol=1e-5
        )


def test_velocity_dropout_zeroes_whole_states_and_keeps_the_rest():
    shape = (400, 5, 2)
    fields = [jax.random.normal(jax.random.PRNGKey(i), shape) for i in range(4)]
    batch = Sample(*fields, t=jnp.arange(shape[0]))
    for rate in (0.0, 1.0):
        dropped = drop_velocity(batch, jax.random.PRNGKey(7), rate)
        np.testing.assert_array_equal(dropped.velocity, 0.0 if rate else batch.velocity)
    dropped = drop_velocity(batch, jax.random.PRNGKey(7), 0.25)
    zeroed = np.all(np.asarray(dropped.velocity) == 0.0, axis=(1, 2))
    kept = np.all(np.asarray(dropped.velocity) == np.asarray(batch.velocity), axis=(1, 2))
    assert np.all(zeroed ^ kept), "a state was only partly zeroed"
    assert 0.15 < zeroed.mean() < 0.35, zeroed.mean()
    for name in ("positions", "goals", "expert_action", "t"):
        np.testing.assert_array_equal(getattr(dropped, name), getattr(batch, name))


def test_imitation_loss_is_the_mean_squared_error_per_robot(setup):
    config, world, learner = setup
    state = learner.init(jax.random.PRNGKey(0))
    batch = buffer.sample(state.buffer, jax.random.PRNGKey(0), 2)
    from umpjax.sim.world import observe

    u = learner.actor.apply(
        state.actor.params, observe(batch.positions, batch.goals, batch.velocity, world)
    )
    target = jnp.ones_like(batch.expert_action) * 0.1
    expected = jnp.mean(jnp.sum((u - target.reshape(-1, 2)) ** 2, axis=-1))
    got = imitation_loss(
        learner.actor, state.actor.params, batch._replace(expert_action=target), world
    )
    np.testing.assert_allclose(got, expected, rtol=1e-6)


@contextlib.contextmanager
def xla_compiles():
    """The names of the functions XLA compiles inside the block (`jax.monitoring`)."""
    names = []

    def listen(event, seconds, fun_name="", **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            names.append(fun_name)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        yield names
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def test_a_chunk_compiles_once_and_lowers_the_loss(setup):
    config, world, learner = setup
    config = config.copy_and_resolve_references()
    config.il.updates_per_epoch = 25
    config.il.velocity_dropout = 0.25  # the dropout path compiles into the same chunk
    learner = make_imitation(TrainingParams.from_config(config))
    state = learner.init(jax.random.PRNGKey(0))
    with xla_compiles() as compiled:
        state, first = learner.train_chunk(state, 1)
    assert [name for name in compiled if "train_chunk" in name], compiled  # the guard sees it
    losses = []
    with xla_compiles() as compiled:
        for _ in range(3):
            state, m = learner.train_chunk(state, 1)
            losses.append(float(m["loss"][0]))
    assert not [name for name in compiled if "train_chunk" in name], "a chunk recompiled"
    assert int(state.epoch) == 4
    assert losses[-1] < float(first["loss"][0]), (float(first["loss"][0]), losses)


def test_exported_policy_is_the_mean_of_the_last_epochs(setup):
    config, world, _ = setup
    config = config.copy_and_resolve_references()
    config.il.update(epochs=4, average_epochs=3)
    learner = make_imitation(TrainingParams.from_config(config))
    state = learner.init(jax.random.PRNGKey(0))
    iterates = []
    for epoch in range(4):
        state, _ = learner.train_chunk(state, 1)
        iterates.append(jax.device_get(state.actor.params))  # the next chunk donates state
        if epoch == 0:  # before the window the policy is the iterate itself
            chex.assert_trees_all_equal(state.policy_params, state.actor.params)
    mean = jax.tree.map(lambda *x: sum(x) / 3, *iterates[1:])
    chex.assert_trees_all_close(state.policy_params, mean, rtol=1e-5, atol=1e-7)
    assert not np.allclose(jax.tree.leaves(iterates[-1])[0], jax.tree.leaves(mean)[0])


@pytest.mark.parametrize("average_epochs, allowed", [(0, ">= 1"), (3, "and il.epochs=2")])
def test_an_averaging_window_outside_the_epochs_is_a_clear_error(setup, average_epochs, allowed):
    config, world, _ = setup
    config = config.copy_and_resolve_references()
    config.il.average_epochs = average_epochs
    with pytest.raises(ValueError, match=f"il.average_epochs={average_epochs}: .*{allowed}"):
        make_imitation(TrainingParams.from_config(config))

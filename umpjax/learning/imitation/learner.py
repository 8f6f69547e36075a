"""Imitation learning of the LSAP expert (§III-B, eq. 16), compiled end to end.

One epoch: roll out `trajectories` simulations, each driven by the expert with
probability β(epoch) = β₀·decay^epoch and by the GNN otherwise (online DAgger); label every
visited state with the expert's action; write the states into a replay ring buffer; take
`updates_per_epoch` AdamW steps on ||Φ(O, S) − U*||². The policy the stage exports is the
mean of the actor's parameters after each of its last `average_epochs` epochs (stochastic
weight averaging; the last epoch's parameters when 1). `train_chunk` scans a chunk of epochs
into one compiled call; Python only runs between chunks.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState

from umpjax.learning import buffer, stages
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.imitation.params import ILParams
from umpjax.learning.optim import cosine_schedule, tail_average
from umpjax.policies import gnn, policies
from umpjax.policies.rollout import evaluate_actor, unroll
from umpjax.runtime import devices
from umpjax.sim.world import WorldParams, graphs_tuple, observe, reset, sense


class ILState(NamedTuple):
    actor: TrainState  # the AdamW iterate; it drives the policy's rollouts
    policy_params: dict  # the exported policy: see `tail_average`
    buffer: buffer.BufferState
    key: jax.Array
    epoch: jax.Array  # () int32, epochs completed


class Sample(NamedTuple):
    """One visited world state, (N, 2) each, and the expert's action there (N, 2)."""

    positions: jax.Array
    goals: jax.Array
    velocity: jax.Array
    expert_action: jax.Array
    t: jax.Array  # () int32, the step (for a network that observes time)


def expert_probability(epoch, config) -> jax.Array:
    """β(epoch): chance that a trajectory is driven by the expert (code: 0.5·0.99^epoch)."""
    return config.expert_prob * config.expert_decay ** jnp.asarray(epoch, jnp.float32)


def learning_rate_schedule(il: ILParams) -> float | optax.Schedule:
    """IL learning rate: `learning_rate` throughout (paper), or a cosine decay to
    `learning_rate_final` over all `epochs·updates_per_epoch` updates."""
    return cosine_schedule(
        il.learning_rate, il.learning_rate_final, il.epochs * il.updates_per_epoch
    )


def imitation_loss(actor: gnn.Actor, actor_params, batch: Sample, world: WorldParams) -> jax.Array:
    """Eq. 16: mean over robots of ||Φ(O, S) − U*||², batch fields (B, N, 2)."""
    graph = observe(batch.positions, batch.goals, batch.velocity, world, batch.t)
    u = actor.apply(actor_params, graph)
    return jnp.mean(jnp.sum((u - batch.expert_action.reshape(u.shape)) ** 2, axis=-1))


def drop_velocity(batch: Sample, key: jax.Array, rate: float) -> Sample:
    """Velocity dropout: zeroes the observed velocity of every robot in a fraction `rate` of
    the states of a batch, so that states like the start of a rollout (velocity zero,
    docs/design.md §4) are not rare in training. The LSAP expert's action depends on positions and
    goals only: the label stays exact."""
    keep = jax.random.uniform(key, (batch.velocity.shape[0],) + (1,) * (batch.velocity.ndim - 1))
    return batch._replace(velocity=jnp.where(keep >= rate, batch.velocity, 0.0))


def collect(
    actor: gnn.Actor,
    actor_params,
    key: jax.Array,
    expert_prob,
    world: WorldParams,
    trajectories: int,
    expert_warm_eps_start: float | None = None,
    action_noise: float = 0.0,
    group: int = 0,
) -> Sample:
    """Rollouts with mixed drivers; returns every visited state, fields (B·T, N, ...).

    group: roll out the trajectories `group` at a time, one batch after the other (0: all
    in one batch; it must divide `trajectories`). The states are the same either way. On a
    CPU small batches are faster: the expert's auction is a while loop in which a batch
    bids until its slowest problem is solved.

    action_noise: σ (m/s) of Gaussian noise added to the driver's action before it is
    applied (DART, Laskey et al. 2017); the label stays the expert's clean action. The
    observed velocity is the last applied action, so without noise an expert-driven
    trajectory lets the network copy its own velocity instead of reading the scene.
    """
    expert = policies.lsap(world, expert_warm_eps_start)
    student = policies.actor_policy(actor, actor_params)

    def record(memory, state, action, extras, next_state):
        return memory, Sample(
            state.positions, state.goals, state.velocity, extras["expert_action"], state.t
        )

    def one(key):
        reset_key, driver_key, noise_key = jax.random.split(key, 3)
        driver = policies.dagger(expert, student, jax.random.uniform(driver_key) < expert_prob)
        if action_noise > 0.0:
            driver = policies.with_noise(driver, action_noise)
        return unroll(driver, reset(reset_key, world), noise_key, world, world.horizon, record)[1]

    keys = jax.random.split(key, trajectories)
    group = group or trajectories
    keys = devices.split(keys.reshape(-1, group, *keys.shape[1:]), axis=1)
    samples = jax.lax.map(jax.vmap(one), keys)
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[3:]), samples)


def optimizer(il: ILParams) -> optax.GradientTransformation:
    """AdamW at `learning_rate_schedule(il)`, weight decay `il.weight_decay`."""
    return optax.adamw(learning_rate_schedule(il), weight_decay=il.weight_decay)


def make_imitation(params: TrainingParams) -> stages.Learner:
    """The IL learner of `params`: its `il` block (`ILParams`), its world, its `network`,
    and its run's `eval_sims`, `eval_seed` (the held-out evaluation after each epoch)."""
    il, world, run = params.blocks[ILParams.name], params.world, params.run
    actor = params.network.actor(world.max_speed, world.horizon, params.network.shield(world))
    adamw = optimizer(il)
    eval_keys = jax.random.split(jax.random.PRNGKey(run.eval_seed), run.eval_sims)

    def init(key, actor_params=None) -> ILState:
        """Starts from `actor_params` (copied), or from fresh ones when None."""
        init_key, state_key, key = jax.random.split(key, 3)
        state = reset(state_key, world)
        sensing = sense(state, world)
        if actor_params is None:
            actor_params = actor.init(
                init_key, graphs_tuple(sensing.observation, sensing.neighbors)
            )
        else:  # a copy: the training chunk donates its input state
            actor_params = jax.tree.map(jnp.copy, actor_params)
        example = Sample(state.positions, state.goals, state.velocity, state.velocity, state.t)
        # Two buffers: a chunk donates its input state.
        return ILState(
            gnn.train_state(actor, actor_params, adamw),
            jax.tree.map(jnp.copy, actor_params),
            buffer.init(example, il.buffer_size),
            key,
            jnp.array(0, jnp.int32),
        )

    def update(carry, key):
        train_state, replay = carry
        if il.velocity_dropout > 0.0:
            key, dropout_key = jax.random.split(key)
        batch = devices.split(buffer.sample(replay, key, il.batch_size))
        if il.velocity_dropout > 0.0:
            batch = drop_velocity(batch, dropout_key, il.velocity_dropout)
        loss, grads = jax.value_and_grad(imitation_loss, argnums=1)(
            actor, train_state.params, batch, world
        )
        return (train_state.apply_gradients(grads=grads), replay), loss

    def epoch(state: ILState, _):
        key, collect_key, update_key = jax.random.split(state.key, 3)
        beta = expert_probability(state.epoch, il)
        samples = collect(
            actor,
            state.actor.params,
            collect_key,
            beta,
            world,
            il.trajectories,
            run.expert_warm_eps_start,
            il.action_noise,
            il.rollout_group,
        )
        replay = buffer.add_batch(state.buffer, samples)
        (train_state, replay), losses = jax.lax.scan(
            update, (state.actor, replay), jax.random.split(update_key, il.updates_per_epoch)
        )
        policy_params = tail_average(
            state.policy_params, train_state.params, state.epoch + 1, il.epochs, il.average_epochs
        )
        metrics = evaluate_actor(actor, policy_params, eval_keys, world)
        metrics.update(loss=jnp.mean(losses), expert_prob=beta)
        return ILState(train_state, policy_params, replay, key, state.epoch + 1), metrics

    def update_state(state: ILState, key):
        (train_state, replay), loss = update((state.actor, state.buffer), key)
        return state._replace(actor=train_state, buffer=replay), loss

    return stages.Learner(actor, init, stages.chunk(epoch), il.epochs, update_state)

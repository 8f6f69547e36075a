"""TD3 fine-tuning of the imitation-learned actor (§III-C, §IV-B), compiled end to end.

One epoch: roll out `trajectories` simulations of the actor with Gaussian exploration noise,
scoring each robot with eq. 17, r_i = exp(−d_i²/β²) − α·p_i, where d_i is its distance to
the goal the LSAP assigns it; write the transitions (world states, actions, rewards) into a
replay ring buffer; take `updates_per_epoch` TD3 steps: twin per-robot critics regressed on
the clipped double-Q target, the actor and the target networks updated every
`policy_delay` steps. Learning rates follow the paper's epoch schedule (`learning_rates`).

`bc_weight` > 0 adds a behaviour-cloning term to the actor's objective (TD3+BC, Fujimoto &
Gu 2021): maximize Q/mean|Q| − bc_weight·||π(s) − u*(s)||²/u_max², u* the LSAP expert's
action at s, which each transition records anyway (the reward needs the assignment). The
critic then only bends the imitation policy where it pays, near collisions, instead of
eroding the coverage it learned; bc_weight = 0 is the paper's plain TD3.

`monte_carlo_epochs` > 0 regresses the critics, in the first epochs, on each transition's
Monte-Carlo return, recorded with it, instead of the TD target. With τ = 0.005 a TD
target carries a reward about one step further back per 1/τ updates, so Q needs tens of
thousands of updates to reach a return of 100 steps; the return of the behaviour policy
is there at once. While the actor is frozen it is that policy's Q.

`n_step` > 1 shortens the same wait without the return's variance: the target sums n
recorded rewards before it bootstraps, y = Σ_{k<n} γ^k·r_{t+k} + γ^n·min Q'(s_{t+n}, ·)
(uncorrected n-step TD, as in D4PG and Rainbow: the buffer holds the last few epochs, so
the behaviour policy is near the actor), and a reward travels n steps back per 1/τ
updates. A transition within n steps of the horizon bootstraps from the trajectory's last
state, s_T, with γ^(T − t).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState

from umpjax.learning import buffer, stages
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.td3.params import TD3Params
from umpjax.policies import gnn, policies
from umpjax.policies.rollout import evaluate_actor, unroll
from umpjax.runtime import devices
from umpjax.sim import metrics
from umpjax.sim.world import State, WorldParams, clip_speed, observe, reset


class TD3State(NamedTuple):
    """The actor and the twin critics, each with its optimizer state and step as one flax
    `TrainState`, their target networks, the replay buffer. Learner checkpoints of older
    versions (ten loose fields) do not restore into it: train again in a new workdir; an
    exported policy (params only) still loads."""

    actor: TrainState  # step: actor updates
    critic: TrainState  # the twin critics; step: critic updates (the policy delay's phase)
    target_actor_params: dict
    target_critic_params: dict
    buffer: buffer.BufferState
    key: jax.Array
    epoch: jax.Array  # () int32, epochs completed

    @property
    def policy_params(self) -> dict:
        """The policy this stage exports: the actor itself."""
        return self.actor.params


class Transition(NamedTuple):
    """World state (N, 2) each before the step, the applied action (N, 2), the reward
    (N,), the LSAP expert's action at the state (N, 2), the Monte-Carlo return from the
    state (N,), and what the n-step target needs (`n_step_transitions`): the n-step
    reward (N,) and the state it bootstraps from, s_{t+m}, m = min(n, T − t)."""

    positions: jax.Array
    goals: jax.Array
    velocity: jax.Array
    action: jax.Array
    reward: jax.Array
    expert_action: jax.Array
    t: jax.Array  # () int32, the step of the state (for a network that observes time)
    ret: jax.Array  # (N,) the Monte-Carlo return from the state (`monte_carlo_returns`)
    n_step_reward: jax.Array  # (N,) Σ_{k<m} γ^k·r_{t+k}
    bootstrap_positions: jax.Array  # (N, 2) of s_{t+m}
    bootstrap_velocity: jax.Array  # (N, 2) of s_{t+m}
    bootstrap_t: jax.Array  # () int32, t + m


def learning_rates(epoch, td3) -> tuple[jax.Array, jax.Array]:
    """(actor lr, critic lr) at `epoch` (§IV-B): frozen actor and critic lr `critic_lr` for
    `actor_frozen_epochs`; linear over `ramp_epochs` to `actor_lr_final`, `critic_lr_final`;
    then constant. Paper: 100 epochs at (0, 1e-4), 50 to (1e-5, 5e-5), constant to 500."""
    progress = jnp.clip(
        (jnp.asarray(epoch, jnp.float32) - td3.actor_frozen_epochs) / td3.ramp_epochs, 0.0, 1.0
    )
    actor_lr = progress * td3.actor_lr_final
    critic_lr = td3.critic_lr + progress * (td3.critic_lr_final - td3.critic_lr)
    return actor_lr, critic_lr


def td3_target(
    critic,
    target_critic_params,
    target_actor_params,
    actor,
    next_graph,
    reward_,
    discount,
    key,
    td3,
    max_speed,
) -> jax.Array:
    """y = r + γ^m·min(Q'_1, Q'_2)(s', clip(π'(s') + clip(ε, −c, c))), ε ~ N(0, σ²), per
    robot: r the n-step reward, s' = s_{t+m} and `discount` γ^m (`n_step_transitions`; the
    paper's one-step target at n = 1: r_t, s_{t+1}, γ).

    The authors' target has no `done` term: every robot stays in the task to the horizon.
    """
    next_action = actor.apply(target_actor_params, next_graph)
    noise = jnp.clip(
        td3.target_noise * jax.random.normal(key, next_action.shape),
        -td3.target_noise_clip,
        td3.target_noise_clip,
    )
    next_action = clip_speed(next_action + noise, max_speed)
    q_next = critic.apply(target_critic_params, next_graph, next_action)  # (2, nodes)
    return reward_ + discount * jnp.min(q_next, axis=0)


def actor_objective(
    actor,
    critic,
    actor_params,
    critic_params,
    graph,
    expert_action,
    bc_weight: float,
    max_speed: float,
) -> tuple[jax.Array, jax.Array]:
    """(loss, bc) of the actor: −mean Q_1(s, π(s)) (plain TD3, bc_weight = 0), or TD3+BC's
    −mean Q_1/mean|Q_1| + bc_weight·bc, bc = mean ||π(s) − u*||²/u_max² (always returned:
    how far the actor has moved from the expert)."""
    action = actor.apply(actor_params, graph)
    q = critic.apply(critic_params, graph, action)[0]
    bc = jnp.mean(jnp.sum((action - expert_action) ** 2, axis=-1)) / max_speed**2
    if bc_weight == 0.0:
        return -jnp.mean(q), bc
    q_scale = jax.lax.stop_gradient(jnp.mean(jnp.abs(q))) + 1e-6
    return -jnp.mean(q) / q_scale + bc_weight * bc, bc


def monte_carlo_returns(rewards: jax.Array, gamma: float) -> jax.Array:
    """G_t = Σ_{s=t}^{T−1} γ^{s−t}·r_s + γ^{T−t}·r_{T−1}/(1 − γ) of rewards (T, ...) along
    their leading axis: the rewards to T, then the last one held for ever. The authors'
    target has no `done`, so Q values a horizon without end, and a robot on its goal at T
    stays on it."""

    def back(g, r):
        g = r + gamma * g
        return g, g

    tail = rewards[-1] / (1.0 - gamma)  # G_{T−1}
    _, returns = jax.lax.scan(back, tail, rewards[:-1], reverse=True)
    return jnp.concatenate([returns, tail[None]])


def n_step_transitions(steps: Transition, last: State, n: int, gamma: float) -> Transition:
    """`steps` (one trajectory, fields (T, ...)) with each transition's n-step reward,
    Σ_{k<m} γ^k·r_{t+k}, and the state it bootstraps from, s_{t+m}, m = min(n, T − t):
    the trajectory's `last` state, s_T, for the last n − 1 steps. n = 1: r_t, s_{t+1};
    n ≥ T: every reward to the horizon, then s_T (the same as n = T)."""
    horizon = steps.reward.shape[0]
    n = min(n, horizon)
    padded = jnp.concatenate([steps.reward, jnp.zeros((n - 1, *steps.reward.shape[1:]))])
    index = jnp.minimum(jnp.arange(horizon) + n, horizon)
    return steps._replace(
        n_step_reward=sum(gamma**k * padded[k : k + horizon] for k in range(n)),
        bootstrap_positions=jnp.concatenate([steps.positions, last.positions[None]])[index],
        bootstrap_velocity=jnp.concatenate([steps.velocity, last.velocity[None]])[index],
        bootstrap_t=jnp.concatenate([steps.t, last.t[None]])[index],
    )


def start_values(critic, critic_params, transitions: Transition, world: WorldParams):
    """(Q, G): the critic's Q_1 on each trajectory's first state and applied action, and
    that robot's Monte-Carlo return from there (`monte_carlo_returns`), each a mean over
    robots and trajectories.

    `transitions` are `collect`'s, trajectory by trajectory; given the critic before it
    trains on them, they are held out.
    """
    first = jax.tree.map(lambda x: x.reshape(-1, world.horizon, *x.shape[1:])[:, 0], transitions)
    graph = observe(first.positions, first.goals, first.velocity, world, first.t)
    q = critic.apply(critic_params, graph, first.action.reshape(-1, 2))[0]
    return jnp.mean(q), jnp.mean(first.ret)


def collect(
    actor, actor_params, key, world: WorldParams, td3, expert_warm_eps_start: float | None = None
) -> Transition:
    """Noisy rollouts of the actor; returns every transition, fields (B·T, N, ...).

    The record's memory is the LSAP solved on the current state, warm-started step to
    step: it gives the expert action there, and, solved again on the next state, the
    assignment of eq. 17's reward.
    """
    driver = policies.with_noise(
        policies.actor_policy(actor, actor_params), td3.explore_noise, world.max_speed
    )

    def record(lsap, state, action, extras, next_state):
        expert_u = policies.head_to(
            state.positions, state.goals[lsap.assignment], world.max_speed, world.dt
        )
        lsap = policies.lsap_solve(next_state, lsap, expert_warm_eps_start)
        r = metrics.reward(
            next_state.positions,
            next_state.goals,
            lsap.assignment,
            world.radius,
            td3.alpha,
            td3.beta,
        )
        return lsap, Transition(
            # ret: the reward until the trajectory is complete (`one`)
            state.positions,
            state.goals,
            state.velocity,
            action,
            r,
            expert_u,
            state.t,
            r,
            # the n-step fields: one step, until the trajectory is complete (`one`)
            r,
            next_state.positions,
            next_state.velocity,
            next_state.t,
        )

    def one(key):
        reset_key, noise_key = jax.random.split(key)
        state = reset(reset_key, world)
        (last, _, _), steps = unroll(
            driver, state, noise_key, world, world.horizon, record, policies.lsap_solve(state, None)
        )
        steps = steps._replace(ret=monte_carlo_returns(steps.reward, td3.gamma))
        return n_step_transitions(steps, last, td3.n_step, td3.gamma)

    transitions = jax.vmap(one)(devices.split(jax.random.split(key, td3.trajectories)))
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), transitions)


def make_td3(params: TrainingParams) -> stages.Learner:
    """The TD3 learner of `params`: its `td3` block (`TD3Params`) in its world, its `network`
    (sizing both actor and critics), and its run's `eval_sims` and `eval_seed`."""
    td3, world, run = params.blocks[TD3Params.name], params.world, params.run
    actor = params.network.actor(world.max_speed, world.horizon, params.network.shield(world))
    critic = params.network.twin_critic(world.horizon)
    # inject_hyperparams makes the learning rate part of the optimizer state, so the epoch
    # schedule is applied inside the compiled loop.
    actor_optimizer = optax.inject_hyperparams(optax.adamw)(
        learning_rate=0.0, weight_decay=td3.weight_decay
    )
    critic_optimizer = optax.inject_hyperparams(optax.adamw)(
        learning_rate=td3.critic_lr, weight_decay=td3.weight_decay
    )
    eval_keys = jax.random.split(jax.random.PRNGKey(run.eval_seed), run.eval_sims)

    def init(key, actor_params=None) -> TD3State:
        if actor_params is None:
            raise ValueError(
                "td3 fine-tunes a trained actor: pass actor_params (the policy "
                "of the stage it starts from)"
            )
        critic_key, state_key, key = jax.random.split(key, 3)
        state = reset(state_key, world)
        graph = observe(state.positions, state.goals, state.velocity, world)
        critic_params = critic.init(critic_key, graph, state.velocity)
        example = Transition(
            state.positions,
            state.goals,
            state.velocity,
            state.velocity,
            jnp.zeros(world.n_agents),
            state.velocity,
            state.t,
            jnp.zeros(world.n_agents),
            jnp.zeros(world.n_agents),
            state.positions,
            state.velocity,
            state.t,
        )
        # Targets start as copies (separate buffers: the training chunk donates its state).
        copy = lambda tree: jax.tree.map(jnp.copy, tree)  # noqa: E731
        return TD3State(
            gnn.train_state(actor, actor_params, actor_optimizer),
            gnn.train_state(critic, critic_params, critic_optimizer),
            copy(actor_params),
            copy(critic_params),
            buffer.init(example, td3.buffer_size),
            key,
            jnp.array(0, jnp.int32),
        )

    def critic_loss(critic_params, graph, action, target):
        q = critic.apply(critic_params, graph, action)  # (2, nodes)
        return jnp.mean(jnp.sum((q - target[None]) ** 2, axis=0)), jnp.mean(q[0])

    def update(state: TD3State, key):
        sample_key, noise_key = jax.random.split(key)
        batch = devices.split(buffer.sample(state.buffer, sample_key, td3.batch_size))
        graph = observe(batch.positions, batch.goals, batch.velocity, world, batch.t)
        action = batch.action.reshape(-1, 2)
        next_graph = observe(
            batch.bootstrap_positions,
            batch.goals,
            batch.bootstrap_velocity,
            world,
            batch.bootstrap_t,
        )
        discount = jnp.repeat(td3.gamma ** (batch.bootstrap_t - batch.t), world.n_agents)
        target = jax.lax.cond(
            state.epoch < td3.monte_carlo_epochs,
            lambda: batch.ret.reshape(-1),
            lambda: td3_target(
                critic,
                state.target_critic_params,
                state.target_actor_params,
                actor,
                next_graph,
                batch.n_step_reward.reshape(-1),
                discount,
                noise_key,
                td3,
                world.max_speed,
            ),
        )
        (c_loss, q), grads = jax.value_and_grad(critic_loss, has_aux=True)(
            state.critic.params, graph, action, jax.lax.stop_gradient(target)
        )
        critic_state = state.critic.apply_gradients(grads=grads)

        def delayed(_):
            (a_loss, bc), grads = jax.value_and_grad(actor_objective, argnums=2, has_aux=True)(
                actor,
                critic,
                state.actor.params,
                critic_state.params,
                graph,
                batch.expert_action.reshape(-1, 2),
                td3.bc_weight,
                world.max_speed,
            )
            actor_state = state.actor.apply_gradients(grads=grads)
            return (
                actor_state,
                a_loss,
                bc,
                optax.incremental_update(actor_state.params, state.target_actor_params, td3.tau),
                optax.incremental_update(critic_state.params, state.target_critic_params, td3.tau),
            )

        def skip(_):
            return (
                state.actor,
                jnp.nan,
                jnp.nan,
                state.target_actor_params,
                state.target_critic_params,
            )

        # state.critic.step: critic updates before this one.
        actor_state, a_loss, bc, target_actor, target_critic = jax.lax.cond(
            state.critic.step % td3.policy_delay == td3.policy_delay - 1, delayed, skip, None
        )
        state = state._replace(
            actor=actor_state,
            critic=critic_state,
            target_actor_params=target_actor,
            target_critic_params=target_critic,
        )
        return state, {"critic_loss": c_loss, "actor_loss": a_loss, "bc_loss": bc, "q": q}

    def set_learning_rates(state: TD3State) -> TD3State:
        def with_lr(opt_state, lr):
            return opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": lr})

        actor_lr, critic_lr = learning_rates(state.epoch, td3)
        return state._replace(
            actor=state.actor.replace(opt_state=with_lr(state.actor.opt_state, actor_lr)),
            critic=state.critic.replace(opt_state=with_lr(state.critic.opt_state, critic_lr)),
        )

    def epoch(state: TD3State, _):
        key, collect_key, update_key = jax.random.split(state.key, 3)
        state = set_learning_rates(state._replace(key=key))
        transitions = collect(
            actor, state.actor.params, collect_key, world, td3, run.expert_warm_eps_start
        )
        start_q, start_return = start_values(critic, state.critic.params, transitions, world)
        state = state._replace(buffer=buffer.add_batch(state.buffer, transitions))
        state, losses = jax.lax.scan(
            update, state, jax.random.split(update_key, td3.updates_per_epoch)
        )
        scores = evaluate_actor(actor, state.actor.params, eval_keys, world)
        scores.update(
            critic_loss=jnp.mean(losses["critic_loss"]),
            actor_loss=jnp.nanmean(losses["actor_loss"]),
            bc_loss=jnp.nanmean(losses["bc_loss"]),
            q=jnp.mean(losses["q"]),
            start_q=start_q,
            start_return=start_return,
            reward=jnp.mean(transitions.reward),
            actor_lr=state.actor.opt_state.hyperparams["learning_rate"],
            critic_lr=state.critic.opt_state.hyperparams["learning_rate"],
        )
        return state._replace(epoch=state.epoch + 1), scores

    return stages.Learner(actor, init, stages.chunk(epoch), td3.epochs, update)

"""Analytic policy gradients through the world: fine-tuning by backpropagation in time.

The world of §II is a pure, differentiable JAX function (x ← x + dt·u, observations are
offsets of positions), so the gradient of a rollout's cost with respect to the actor's
parameters can be taken exactly, as in Brax's APG and SHAC (Xu et al. 2022), instead of
being estimated by a critic as in TD3. The cost is a smooth stand-in for the two Table I
numbers, discounted like eq. 10:

    J = Σ_t [ γ^t (1/N) Σ_j softmin_τ,i ||x_i(t) − g_j||               (coverage, eq. 7)
              + γ_c^t α_c (1/N) Σ_{i<l} max(0, 1 − ||x_i − x_l|| / d_safe)² ]  (collisions)

The softmin over robots is −τ log Σ_i exp(−d_ij/τ): each goal pulls its nearest robot, and
with weight exp(−Δ/τ) the robots Δ farther behind it, so that a robot that is second to a
goal still feels the goals nobody else is taking. The collision term is a hinge on the pair
distance below d_safe (> 2R), so robots feel each other before they touch. Its discount
γ_c may be 1: Table I counts collisions at every step alike, and a discounted penalty
barely sees a pair that stays in contact late in the episode.

With `apg.coverage_cost="assigned"` the coverage term is instead (1/N) Σ_i ||x_i − g_σ(i)||,
σ the LSAP of the state (warm-started step to step, a constant of the cost): eq. 17's d_i.
The softmin pulls a robot toward a goal only while no other robot is much nearer to it,
so a robot whose neighbourhood is covered feels almost nothing of a free goal 2 m away;
the assignment gives every robot a goal, and a unit pull toward it.

One epoch: `trajectories` fresh simulations run for T steps in windows of `window` steps
(truncated backpropagation: the window's start state is a constant); after each window,
one Adam step on the window's cost, with the gradient's global norm clipped and the
learning rate decaying (cosine) to `learning_rate_final`. The next window starts where the
last one ended. The exported policy is the mean of the iterates after each of the last
`average_epochs` epochs (as in IL: single APG iterates score unevenly from epoch to
epoch). `train_chunk` scans a chunk of epochs into one compiled call, evaluation included.
With `apg.team_sizes` (e.g. '20,50,100') an epoch runs its trajectories at each size in
turn, each size its own scan of windows within the one program.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax.training.train_state import TrainState

from umpjax.learning import stages
from umpjax.learning.apg.params import APGParams
from umpjax.learning.hparams import TrainingParams
from umpjax.learning.optim import cosine_schedule, tail_average
from umpjax.policies import gnn, policies
from umpjax.policies.rollout import evaluate_actor
from umpjax.policies.shield import maybe_filter
from umpjax.runtime import devices
from umpjax.sim.neighbors import squared_distances
from umpjax.sim.world import State, WorldParams, graphs_tuple, reset, sense, step

# Smooths the distance at 0 (m): sqrt(d² + ε²) keeps its gradient finite on a goal.
_DISTANCE_EPS = 1e-3


class APGState(NamedTuple):
    actor: TrainState  # the Adam iterate; it drives the training rollouts
    policy_params: dict  # the exported policy: the mean of the last epochs' iterates
    key: jax.Array
    epoch: jax.Array  # () int32, epochs completed


def coverage_cost(positions: jax.Array, goals: jax.Array, temperature: float) -> jax.Array:
    """(1/N) Σ_j softmin_i ||x_i − g_j|| (m), the smooth stand-in for 1 − c(t).

    positions, goals: (N, 2) -> ().
    """
    d = jnp.sqrt(squared_distances(goals, positions) + _DISTANCE_EPS**2)  # (goals, robots)
    softmin = -temperature * jax.nn.logsumexp(-d / temperature, axis=1)
    return jnp.mean(softmin)


def collision_cost(positions: jax.Array, safe_distance: float) -> jax.Array:
    """(1/N) Σ_{i<l} max(0, 1 − ||x_i − x_l|| / d_safe)², the smooth stand-in for the
    collision count. positions: (N, 2) -> ()."""
    n = positions.shape[0]
    d2 = squared_distances(positions, positions)
    off_diagonal = ~jnp.eye(n, dtype=bool)
    d = jnp.sqrt(jnp.where(off_diagonal, d2, 1.0) + _DISTANCE_EPS**2)
    hinge = jnp.where(off_diagonal, jnp.maximum(0.0, 1.0 - d / safe_distance) ** 2, 0.0)
    return 0.5 * jnp.sum(hinge) / n


def assigned_cost(positions: jax.Array, goals: jax.Array, goal_of: jax.Array) -> jax.Array:
    """(1/N) Σ_i ||x_i − g_σ(i)|| (m), σ the LSAP assignment of the state (the d_i of
    eq. 17): the stand-in for 1 − c(t) when `apg.coverage_cost="assigned"`. Unlike the
    softmin, a robot whose nearby goals are all taken is pulled, at unit strength, toward
    the free goal the expert gives it. positions, goals: (N, 2); goal_of: (N,) -> ()."""
    d2 = jnp.sum((positions - goals[goal_of]) ** 2, axis=-1)
    return jnp.mean(jnp.sqrt(d2 + _DISTANCE_EPS**2))


def window_cost(
    actor: gnn.Actor,
    actor_params,
    state: State,
    expert: policies.LsapCarry | None,
    world: WorldParams,
    apg: APGParams,
    length: int,
    warm_eps_start: float | None = None,
    hidden: jax.Array | None = None,
) -> tuple[jax.Array, tuple[State, policies.LsapCarry | None, dict, jax.Array | None]]:
    """Σ over `length` steps from `state` (batched: fields (B, N, 2)) of the discounted
    cost (its weights and temperature from `apg`), mean over the batch. `expert`: the
    LSAP of each simulation's state, warm-started step to step (`coverage_cost="assigned"`;
    None otherwise). `hidden`: the robots' recurrent states (B·N, H) of an actor with a
    memory (None without). Returns (cost, (state after the window, its LSAP, mean terms,
    the recurrent states after it)).

    A scan of its own rather than `rollout.unroll`: the GNN sees one `GraphsTuple` of the
    whole batch per step, which differentiates faster than `unroll` vmapped over the
    simulations (docs/design.md §11); sensing and dynamics are still `world.sense` and
    `world.step`."""

    def body(carry, _):
        state, expert, hidden = carry
        sensing = jax.vmap(lambda s: sense(s, world))(state)
        graph = graphs_tuple(sensing.observation, sensing.neighbors, state.t)
        if hidden is None:
            u = actor.apply(actor_params, graph)
        else:
            u, hidden = actor.apply(actor_params, graph, hidden=hidden)
        u = maybe_filter(actor.shield, u, graph.nodes)
        state = jax.vmap(lambda s, a: step(s, a, world))(state, u.reshape(state.velocity.shape))
        if expert is None:
            cover = jax.vmap(lambda x, g: coverage_cost(x, g, apg.temperature))(
                state.positions, state.goals
            )
        else:  # the assignment is a constant of the cost: no gradient through the auction
            expert = jax.vmap(lambda s, c: policies.lsap_solve(s, c, warm_eps_start))(
                jax.lax.stop_gradient(state), expert
            )
            cover = jax.vmap(assigned_cost)(state.positions, state.goals, expert.assignment)
        collide = jax.vmap(lambda x: collision_cost(x, apg.safe_distance))(state.positions)
        t = state.t.astype(jnp.float32)
        cost = jnp.mean(
            (apg.coverage_gamma or world.gamma) ** t * cover
            + apg.collision_gamma**t * apg.collision_weight * collide
        )
        return (state, expert, hidden), (cost, jnp.mean(cover), jnp.mean(collide))

    (state, expert, hidden), (costs, cover, collide) = jax.lax.scan(
        body, (state, expert, hidden), None, length=length
    )
    return jnp.sum(costs), (
        state,
        expert,
        {"coverage_cost": jnp.mean(cover), "collision_cost": jnp.mean(collide)},
        hidden,
    )


def start_states(key: jax.Array, world: WorldParams, apg: APGParams) -> State:
    """The `apg.trajectories` start states of an epoch (fields (B, ...)): trajectory b in
    the square of side sqrt(N / ρ_b), ρ_b the b-th density of `apg.densities` cyclically,
    or the world's density when none is given."""
    keys = jax.random.split(key, apg.trajectories)
    densities = apg.rollout_densities()
    if not densities:
        return jax.vmap(lambda k: reset(k, world))(keys)
    sides = [world.replace(density=d).width for d in densities]
    widths = jnp.array(sides, jnp.float32)[jnp.arange(apg.trajectories) % len(densities)]
    return jax.vmap(lambda k, w: reset(k, world, w))(keys, widths)


def make_apg(params: TrainingParams) -> stages.Learner:
    """The APG learner of `params`: its `apg` block (`APGParams`; the fields are documented
    there) in its world (at `apg.n_agents` robots when set), its `network`, and its run's
    `eval_sims` and `eval_seed` (the held-out evaluation after each epoch); its rollouts
    at each of `apg.sizes`."""
    apg, run = params.blocks[APGParams.name], params.run
    world = apg.stage_world(params.world)  # the held-out evaluation's
    rollout_worlds = [params.world.replace(n_agents=n) for n in apg.sizes(params.world)]
    windows = world.horizon // apg.window
    actor = params.network.actor(world.max_speed, world.horizon, params.network.shield(world))
    optimizer = optax.chain(
        optax.clip_by_global_norm(apg.max_grad_norm),
        optax.adam(
            cosine_schedule(
                apg.learning_rate,
                apg.learning_rate_final,
                apg.epochs * windows * len(rollout_worlds),
            )
        ),
    )
    eval_keys = jax.random.split(jax.random.PRNGKey(run.eval_seed), run.eval_sims)

    def init(key, actor_params=None) -> APGState:
        if actor_params is None:
            raise ValueError(
                "apg fine-tunes a trained actor: pass actor_params (the policy "
                "of the stage it starts from)"
            )
        # A copy: the training chunk donates its input state.
        actor_params = jax.tree.map(jnp.copy, actor_params)
        return APGState(
            gnn.train_state(actor, actor_params, optimizer),
            jax.tree.map(jnp.copy, actor_params),
            key,
            jnp.array(0, jnp.int32),
        )

    def update(carry, _, world: WorldParams):
        train_state, state, expert, hidden = carry
        cost_and_grad = jax.value_and_grad(
            lambda params, state, expert, hidden: window_cost(
                actor,
                params,
                state,
                expert,
                world,
                apg,
                apg.window,
                run.expert_warm_eps_start,
                hidden,
            ),
            has_aux=True,
        )
        (cost, (state, expert, terms, hidden)), grads = cost_and_grad(
            train_state.params, state, expert, hidden
        )
        # Gradients through time can blow up (a window's norm reached 490, then inf): such a
        # window is skipped, parameters, optimizer state and step unchanged, and counted.
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grads)]))
        keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(finite, a, b), new, old)  # noqa: E731
        terms.update(
            cost=cost, grad_norm=optax.global_norm(grads), skipped=1.0 - finite.astype(jnp.float32)
        )
        return (
            keep(train_state.apply_gradients(grads=grads), train_state),
            jax.lax.stop_gradient(state),
            expert,
            jax.lax.stop_gradient(hidden),  # the window's start: a constant, as its state
        ), terms

    def epoch(state: APGState, _):
        key, *reset_keys = jax.random.split(state.key, 1 + len(rollout_worlds))
        train_state, terms = state.actor, []
        for rollout_world, reset_key in zip(rollout_worlds, reset_keys):  # each size in turn
            worlds = start_states(reset_key, rollout_world, apg)
            worlds = devices.split(worlds)  # the windows' simulations split over the devices
            expert = (
                jax.vmap(lambda s: policies.lsap_solve(s, None))(worlds)
                if apg.coverage_cost == "assigned"
                else None
            )
            hidden = (  # the robots' recurrent states, zero at the start
                jnp.zeros((apg.trajectories * rollout_world.n_agents, actor.memory), jnp.float32)
                if actor.memory
                else None
            )
            (train_state, _, _, _), size_terms = jax.lax.scan(
                functools.partial(update, world=rollout_world),
                (train_state, worlds, expert, hidden),
                None,
                length=windows,
            )
            terms.append(size_terms)
        terms = jax.tree.map(lambda *t: jnp.concatenate(t), *terms)
        policy_params = tail_average(
            state.policy_params, train_state.params, state.epoch + 1, apg.epochs, apg.average_epochs
        )
        metrics = evaluate_actor(actor, policy_params, eval_keys, world)
        metrics.update({name: jnp.nanmean(v) for name, v in terms.items()})
        return APGState(train_state, policy_params, key, state.epoch + 1), metrics

    return stages.Learner(actor, init, stages.chunk(epoch), apg.epochs)

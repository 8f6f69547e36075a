"""The policies of §II–III: the centralized LSAP expert and CAPT, the d-hop baselines, the
GNN, and the drivers that the learners collect with (DAgger's mixture, exploration noise).

A policy is a pair of pure functions, so that a rollout of any of them is one `lax.scan`
(`rollout.unroll`): `init(state, sensing) -> carry` at t = 0, and `act(carry, state,
sensing, key) -> (carry, action, extras)` at each step. The carry holds what a policy
remembers (warm-start prices, CAPT's plan); actions are (N, 2) velocities; extras are
what it reports besides (a dict: the DAgger label; empty for most).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from umpjax.policies import gnn, policy_names
from umpjax.policies.shield import Shield, maybe_filter
from umpjax.sim.neighbors import pairwise_distances
from umpjax.sim.world import Sensing, State, WorldParams, clip_speed, graphs_tuple
from umpjax.solver import assignment


class Policy(NamedTuple):
    init: Callable[[State, Sensing], Any]
    act: Callable[[Any, State, Sensing, jax.Array], tuple[Any, jax.Array, dict]]


def head_to(positions: jax.Array, targets: jax.Array, speed, dt: float) -> jax.Array:
    """Velocity straight to each target at `speed`, without overshooting it.

    positions, targets: (N, 2); speed: () or (N,) -> (N, 2) with norm min(speed, d/dt).
    """
    offset = targets - positions
    distance = jnp.linalg.norm(offset, axis=-1, keepdims=True)
    speed = jnp.broadcast_to(jnp.asarray(speed, distance.dtype), distance.shape[:-1])
    return offset / jnp.maximum(distance, 1e-12) * jnp.minimum(speed[..., None], distance / dt)


class LsapCarry(NamedTuple):
    prices: jax.Array  # (N,) auction prices of the goals, the warm start of the next step
    assignment: jax.Array  # (N,) goal of each robot at the previous step
    converged: jax.Array  # () every solve so far converged


def lsap_solve(
    state: State, carry: LsapCarry | None, warm_eps_start: float | None = None
) -> LsapCarry:
    """P_LSAP(t) of eq. 11 on D_ij = ||x_i - g_j||, warm-started from the last solve.

    warm_eps_start: first ε of a warm solve (cost units). The default (ε_final at once)
    is fastest when robots follow the expert, whose last assignment stays optimal; for
    states visited by another policy (IL relabelling, RL rewards) a short ε-scaling from
    about 0.01 m re-solves several times faster.
    """
    cost = pairwise_distances(state.positions, state.goals)
    if carry is None:
        result = assignment.auction(cost)
        return LsapCarry(result.prices, result.assignment, result.converged)
    result = assignment.auction(
        cost, init_prices=carry.prices, init_assignment=carry.assignment, eps_start=warm_eps_start
    )
    return LsapCarry(result.prices, result.assignment, carry.converged & result.converged)


def lsap(params: WorldParams, warm_eps_start: float | None = None) -> Policy:
    """Centralized expert: re-solve the LSAP every step, go straight at u_max (§II)."""

    def init(state, sensing):
        return lsap_solve(state, None)

    def act(carry, state, sensing, key):
        carry = lsap_solve(state, carry, warm_eps_start)
        targets = state.goals[carry.assignment]
        return carry, head_to(state.positions, targets, params.max_speed, params.dt), {}

    return Policy(init, act)


class CaptPlan(NamedTuple):
    targets: jax.Array  # (N, 2) goal of each robot
    speed: jax.Array  # (N,) constant speed, so that all arrive at t_f together
    converged: jax.Array  # ()


def capt(params: WorldParams) -> Policy:
    """CAPT (eq. 12): LSAP on D² at t = 0, constant velocities, simultaneous arrival."""

    def init(state, sensing):
        cost = pairwise_distances(state.positions, state.goals) ** 2
        result = assignment.auction(cost)
        targets = state.goals[result.assignment]
        distance = jnp.linalg.norm(targets - state.positions, axis=-1)
        t_final = jnp.maximum(jnp.max(distance) / params.max_speed, 1e-12)
        return CaptPlan(targets, distance / t_final, result.converged)

    def act(plan, state, sensing, key):
        return plan, head_to(state.positions, plan.targets, plan.speed, params.dt), {}

    return Policy(init, act)


def hop0(params: WorldParams) -> Policy:
    """0-hop: every robot heads to its nearest goal."""

    def act(carry, state, sensing, key):
        targets = state.goals[sensing.nearest_goals[:, 0]]
        return carry, head_to(state.positions, targets, params.max_speed, params.dt), {}

    return Policy(lambda state, sensing: (), act)


def _first_occurrence(ids: jax.Array) -> jax.Array:
    """(m,) -> (m,) bool, True where ids[a] does not appear in ids[:a] (dedup a padded set)."""
    m = ids.shape[0]
    earlier = jnp.tril(jnp.ones((m, m), dtype=bool), k=-1)
    return ~jnp.any((ids[:, None] == ids[None, :]) & earlier, axis=1)


def hop_neighborhood(neighbors: jax.Array, hops: int) -> jax.Array:
    """Robots within `hops` hops of each robot along received edges, itself first.

    neighbors: (N, k) -> (N, 1 + k + ... + k^hops), with repeats (see _first_occurrence).
    """
    frontier = jnp.arange(neighbors.shape[0])[:, None]
    layers = [frontier]
    for _ in range(hops):
        frontier = neighbors[frontier].reshape(neighbors.shape[0], -1)
        layers.append(frontier)
    return jnp.concatenate(layers, axis=1)


class HopCarry(NamedTuple):
    converged: jax.Array  # () every local solve so far converged


def hop(params: WorldParams, hops: int) -> Policy:
    """d-hop (§II-B, docs/design.md §6): each robot solves a local rectangular LSAP over the robots
    within d hops and the k nearest goals of those within d-1 hops, then heads to its goal
    (or stays if left unassigned)."""
    if hops < 1:
        raise ValueError(f"hops={hops!r}: the d-hop policy needs d >= 1 (hop0 is its own)")

    def act(carry, state, sensing, key):
        robots = hop_neighborhood(sensing.neighbors, hops)  # (N, R)
        goal_owners = hop_neighborhood(sensing.neighbors, hops - 1)  # (N, R')
        goals = sensing.nearest_goals[goal_owners].reshape(params.n_agents, -1)  # (N, G)

        def local(robot_ids, goal_ids):
            cost = pairwise_distances(state.positions[robot_ids], state.goals[goal_ids])
            return assignment.auction(
                cost, row_valid=_first_occurrence(robot_ids), col_valid=_first_occurrence(goal_ids)
            )

        result = jax.vmap(local)(robots, goals)
        own = result.assignment[:, 0]  # row 0 is the robot itself
        assigned = own >= 0
        own_goal = jnp.take_along_axis(goals, jnp.maximum(own, 0)[:, None], axis=1)[:, 0]
        targets = jnp.where(assigned[:, None], state.goals[own_goal], state.positions)
        carry = HopCarry(carry.converged & jnp.all(result.converged))
        return carry, head_to(state.positions, targets, params.max_speed, params.dt), {}

    return Policy(lambda state, sensing: HopCarry(jnp.array(True)), act)


def baseline(name: str, params: WorldParams) -> Policy:
    """The baseline policy called `name` ('lsap', 'capt', 'hop0', 'hopD' for D >= 1, or
    any other of `policy_names.BASELINES`)."""
    found = policy_names.baseline(name)
    if found is None:
        raise ValueError(
            f"policy={name!r}: unknown baseline; allowed: "
            f"{policy_names.baselines_allowed()}, or gnn with a checkpoint"
        )
    return found.make(params)


def learned(apply_fn: Callable, actor_params, shield: Shield | None = None) -> Policy:
    """A GNN actor Φ(O, S) (§III) as a policy: `apply_fn(actor_params, graph) -> (N, 2)`,
    its actions through `shield` if given (`umpjax.policies.shield`)."""

    def act(carry, state, sensing, key):
        graph = graphs_tuple(sensing.observation, sensing.neighbors, state.t)
        action = maybe_filter(shield, apply_fn(actor_params, graph), sensing.observation)
        return carry, action, {}

    return Policy(lambda state, sensing: (), act)


def actor_policy(actor: gnn.Actor, actor_params) -> Policy:
    """The GNN actor as a policy, messages every step, acting through `actor.shield`:
    `learned`, or for an actor with a memory (`actor.memory` > 0) one whose carry is each
    robot's state h, zero at the start."""
    if not actor.memory:
        return learned(actor.apply, actor_params, actor.shield)

    def init(state, sensing):
        return jnp.zeros((state.positions.shape[0], actor.memory), jnp.float32)

    def act(hidden, state, sensing, key):
        graph = graphs_tuple(sensing.observation, sensing.neighbors, state.t)
        action, hidden = actor.apply(actor_params, graph, hidden=hidden)
        return hidden, maybe_filter(actor.shield, action, sensing.observation), {}

    return Policy(init, act)


def delayed(actor: gnn.Actor, actor_params, comm_steps: int) -> Policy:
    """The GNN actor when messages cross one graph edge per communication round and rounds
    happen every `comm_steps` steps (docs/design.md §8); 0: every tap is exchanged within
    the step, which is `learned`.

    Each layer's filter (eq. 14, or the edge or attention shift) keeps its taps
    [Z, S Z, ..., S^(K-1) Z] of the last step in the carry. At a round (t a multiple of
    comm_steps) robot i receives, for k >= 1, the shift over its in-neighbours of their
    tap k-1 of the last step: S^k Z becomes S(t) · (S^(k-1) Z)(t-1), and an edge message
    is made of what its sender held at t-1 and of the sender's offset as the receiver sees
    it at t. Between rounds it holds what it received. Z, its own tap, is always fresh, so
    information from h hops away is h rounds old. Nothing is received before the first
    round (the carry starts at zero).
    """
    if comm_steps == 0:
        return actor_policy(actor, actor_params)
    layers, taps_k, features = actor.num_layers, actor.filter_taps, actor.features

    def init(state, sensing):
        n = state.positions.shape[0]
        taps = jnp.zeros((layers, taps_k, n, features), jnp.float32)
        return taps, (jnp.zeros((n, actor.memory), jnp.float32) if actor.memory else None)

    def act(carry, state, sensing, key):
        taps, hidden = carry
        graph = graphs_tuple(sensing.observation, sensing.neighbors, state.t)
        fresh = state.t % comm_steps == 0
        out, variables = actor.apply(
            actor_params, graph, (taps, fresh), hidden, mutable=["intermediates"]
        )
        action, hidden = out if actor.memory else (out, None)
        used = variables["intermediates"]["gnn"]
        taps = jnp.stack([used[f"layer_{i}"]["filter"]["taps"][0] for i in range(layers)])
        return (taps, hidden), maybe_filter(actor.shield, action, sensing.observation), {}

    return Policy(init, act)


def dagger(expert: Policy, student: Policy, use_expert: jax.Array) -> Policy:
    """IL's driver (online DAgger, §III-B): the expert's action where `use_expert` (() bool,
    drawn per trajectory with probability β), else the student's. Both act every step;
    extras["expert_action"] (N, 2) is the expert's action, the label, whoever drives.
    Both must be deterministic: they get no key."""

    def init(state, sensing):
        return expert.init(state, sensing), student.init(state, sensing)

    def act(carry, state, sensing, key):
        expert_carry, student_carry = carry
        expert_carry, expert_u, _ = expert.act(expert_carry, state, sensing, None)
        student_carry, student_u, _ = student.act(student_carry, state, sensing, None)
        u = jnp.where(use_expert, expert_u, student_u)
        return (expert_carry, student_carry), u, {"expert_action": expert_u}

    return Policy(init, act)


def with_noise(policy: Policy, sigma: float, max_speed: float | None = None) -> Policy:
    """`policy`'s action plus σ·ε, ε ~ N(0, I) drawn from the step's key: IL's DART noise
    (clipped by `world.step` alone) and TD3's exploration (`max_speed` given: clipped to
    u_max here, so the action a transition records is the one applied). `policy` must be
    deterministic: the key is the noise's. Extras pass through."""

    def act(carry, state, sensing, key):
        carry, u, extras = policy.act(carry, state, sensing, None)
        u = u + sigma * jax.random.normal(key, u.shape)
        return carry, u if max_speed is None else clip_speed(u, max_speed), extras

    return Policy(policy.init, act)


# The paper's baselines (Table I), by name: evaluate.py's `--config.policies`.
policy_names.register_baseline("lsap", policy_names.Baseline(lsap, "LSAP"))
policy_names.register_baseline("capt", policy_names.Baseline(capt, "CAPT"))
policy_names.register_baseline("hop0", policy_names.Baseline(hop0, "0-Hop", delay_free=True))
policy_names.register_family(
    policy_names.Family(
        r"hop([1-9][0-9]*)",
        "hopD (D >= 1, e.g. hop1)",
        lambda d: policy_names.Baseline(lambda params: hop(params, d), "1-Hop" if d == 1 else None),
    )
)

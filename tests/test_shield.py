"""The safety shield (umpjax/policies/shield.py): no pair of robots that observe each other
closes below d_min = 2R + margin, speeds never grow, motion away is untouched, and a
learned policy with `network.shield_margin` acts through it everywhere."""

import jax
import jax.numpy as jnp
import numpy as np

from umpjax.policies import policies
from umpjax.policies.network_params import NetworkParams
from umpjax.policies.rollout import rollout, rollout_batch
from umpjax.policies.shield import Shield, filter_action, robot_offsets
from umpjax.sim.world import WorldParams, graphs_tuple, reset, sense

SHIELD = Shield(distance=0.11, dt=0.1)


def _observation(offsets):
    """An observation (velocity, k goal offsets, k robot offsets) with these robot offsets."""
    offsets = np.asarray(offsets, np.float32)
    k = offsets.shape[0]
    return jnp.concatenate([jnp.zeros(2 + 2 * k), jnp.asarray(offsets).reshape(-1)])


def test_robot_offsets_are_the_last_2k_entries_of_the_observation():
    world = WorldParams(n_agents=10, density=1.0)
    state = reset(jax.random.PRNGKey(0), world)
    sensing = sense(state, world)
    x = np.asarray(state.positions)
    expected = x[np.asarray(sensing.neighbors)] - x[:, None]
    np.testing.assert_allclose(robot_offsets(sensing.observation), expected, atol=1e-6)


def test_the_approach_is_cut_to_half_the_free_gap_and_the_rest_is_kept():
    # a neighbour 0.21 m ahead on x: the free gap is 0.1 m, half of it in one step of
    # 0.1 s is 0.5 m/s; the sideways part of the velocity is not touched.
    obs = _observation([[0.21, 0.0], [0.0, 5.0], [-5.0, 0.0]])
    out = np.asarray(filter_action(SHIELD, jnp.array([0.9, 0.3]), obs))
    np.testing.assert_allclose(out, [0.5, 0.3], atol=1e-6)
    # moving away, or far from everyone: unchanged
    for u in ([-0.4, 0.2], [0.0, -0.5]):
        np.testing.assert_allclose(filter_action(SHIELD, jnp.array(u), obs), u, atol=1e-7)
    # inside d_min: no approach at all, leaving is free
    close = _observation([[0.1, 0.0], [0.0, 5.0], [-5.0, 0.0]])
    np.testing.assert_allclose(filter_action(SHIELD, jnp.array([0.5, 0.1]), close), [0, 0.1])


def test_speeds_never_grow():
    key_u, key_x = jax.random.split(jax.random.PRNGKey(1))
    u = jax.random.uniform(key_u, (500, 2), minval=-0.5, maxval=0.5)
    offsets = jax.random.uniform(key_x, (500, 3, 2), minval=-0.4, maxval=0.4)
    obs = jnp.concatenate([jnp.zeros((500, 8)), offsets.reshape(500, 6)], axis=1)
    out = filter_action(SHIELD, u, obs)
    assert np.all(np.linalg.norm(out, axis=1) <= np.linalg.norm(u, axis=1) + 1e-6)


def test_every_observed_robots_bound_holds_where_the_half_planes_conflict():
    """u_i·n_ij <= a_ij for each of the k observed robots, exactly, in crowds where the
    passes alone leave some bound broken (neighbours on several sides, inside d_min)."""
    key_u, key_x = jax.random.split(jax.random.PRNGKey(4))
    u = jax.random.uniform(key_u, (2000, 2), minval=-0.5, maxval=0.5)
    offsets = jax.random.uniform(key_x, (2000, 3, 2), minval=-0.15, maxval=0.15)
    obs = jnp.concatenate([jnp.zeros((2000, 8)), offsets.reshape(2000, 6)], axis=1)
    distance = np.linalg.norm(offsets, axis=-1)
    normal = np.asarray(offsets) / distance[..., None]
    allowed = np.maximum(distance - SHIELD.distance, 0.0) / (2 * SHIELD.dt)

    def broken(action):
        return np.einsum("bkd,bd->bk", normal, np.asarray(action)) > allowed + 1e-6

    passes_only = np.asarray(u)
    for _ in range(SHIELD.passes):
        for j in range(3):
            excess = np.maximum(np.einsum("bd,bd->b", passes_only, normal[:, j]) - allowed[:, j], 0)
            passes_only = passes_only - excess[:, None] * normal[:, j]
    assert broken(passes_only).any(axis=1).sum() > 20  # the case the scaling is for
    assert not broken(filter_action(SHIELD, u, obs)).any()


def test_two_robots_driven_head_on_stop_at_d_min():
    """Two robots whose policy drives them straight at each other at full speed: the
    shielded pair never comes closer than d_min, the unshielded one passes through."""
    world = WorldParams(n_agents=2, density=1.0, k=1, horizon=30)

    def head_on(shield):
        def act(carry, state, sensing, key):
            toward = state.positions[::-1] - state.positions
            u = 0.5 * toward / jnp.linalg.norm(toward, axis=1, keepdims=True)
            if shield is not None:
                u = filter_action(shield, u, sensing.observation)
            return carry, u, {}

        return policies.Policy(lambda state, sensing: (), act)

    start = reset(jax.random.PRNGKey(0), world)._replace(
        positions=jnp.array([[1.0, 1.0], [2.0, 1.0]]), goals=jnp.array([[0.0, 0.0], [3, 3]])
    )
    gaps = {}
    for name, shield in (("plain", None), ("shield", Shield(0.11, world.dt))):
        trajectory = rollout(head_on(shield), jax.random.PRNGKey(0), world, True, start=start)
        x = np.asarray(trajectory.positions)
        gaps[name] = np.linalg.norm(x[:, 0] - x[:, 1], axis=1)
    assert gaps["plain"].min() < 2 * world.radius
    assert gaps["shield"].min() >= 0.11 - 1e-6
    assert gaps["shield"][-1] < 0.12  # it still got there


def test_a_learned_policy_with_a_margin_acts_through_the_shield():
    """`network.shield_margin` > 0: the actor carries the shield, its policy's actions are
    the filtered ones, and a crowded world keeps under a hundredth of its collision pair-steps
    (312 to 0 here; pairs that do not observe each other are not shielded); 0: no shield."""
    world = WorldParams(n_agents=40, density=5.0, horizon=40)
    small = dict(features=8, filter_taps=2, num_layers=1, mlp_layers=1, mlp_features=8)
    plain = NetworkParams(**small)
    shielded = NetworkParams(**small, shield_margin=0.01)
    assert plain.shield(world) is None
    actor = shielded.actor(world.max_speed, world.horizon, shielded.shield(world))
    assert actor.shield == Shield(2 * world.radius + 0.01, world.dt)
    state = reset(jax.random.PRNGKey(2), world)
    sensing = sense(state, world)
    graph = graphs_tuple(sensing.observation, sensing.neighbors)
    params = actor.init(jax.random.PRNGKey(0), graph)
    # a read-out scaled up so that the untrained actor moves at full speed
    params = jax.tree_util.tree_map(lambda p: 30.0 * p, params)
    _, action, _ = policies.actor_policy(actor, params).act((), state, sensing, None)
    raw = actor.apply(params, graph)
    np.testing.assert_allclose(action, filter_action(actor.shield, raw, sensing.observation))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    unshielded = plain.actor(world.max_speed, world.horizon)
    runs = {
        name: rollout_batch(policies.actor_policy(a, params), keys, world)
        for name, a in (("plain", unshielded), ("shield", actor))
    }
    plain_pairs, shield_pairs = (float(jnp.sum(r.steps["collisions"])) for r in runs.values())
    assert shield_pairs <= plain_pairs / 100

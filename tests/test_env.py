"""The environment API (umpjax.learning.env, docs/design.md §18): a rollout driven through
`reset`/`step` is the rollout of `rollout_batch`, jitted and vmapped."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from umpjax.learning import trained
from umpjax.learning.env import Env
from umpjax.policies import policies
from umpjax.policies.rollout import rollout_batch
from umpjax.sim import metrics
from umpjax.sim.world import WorldParams, graphs_tuple

WORLD = WorldParams(n_agents=6, density=1.0, horizon=12)
ENV = Env(WORLD)
KEYS = jax.random.split(jax.random.PRNGKey(3), 3)
PRETRAINED = os.path.join(os.path.dirname(os.path.dirname(__file__)), "pretrained", "cpu")


def _drive(policy):
    """jit(vmap) of one episode per key through the env, with the keys `rollout` uses: the
    reset key, then one key per step for the policy."""

    def episode(key):
        reset_key, act_key = jax.random.split(key)
        observations, state = ENV.reset(reset_key)
        carry = policy.init(state.world, observations)

        def body(c, step_key):
            observations, state, carry = c
            carry, actions, _ = policy.act(carry, state.world, observations, step_key)
            observations, state, rewards, dones, info = ENV.step(step_key, state, actions)
            out = (info, rewards, dones, state.world.positions, state.lsap.assignment)
            return (observations, state, carry), out

        first = (state.world.positions, state.world.goals)
        return first, jax.lax.scan(
            body, (observations, state, carry), jax.random.split(act_key, WORLD.horizon)
        )[1]

    return jax.tree.map(np.asarray, jax.jit(jax.vmap(episode))(KEYS))


@pytest.fixture(scope="module", params=["hop1", "gnn"])
def driven(request):
    if request.param == "gnn":
        policy = trained.load_policy(PRETRAINED)
    else:
        policy = policies.baseline(request.param, WORLD)
    reference = rollout_batch(policy, KEYS, WORLD, record_positions=True)
    return jax.tree.map(np.asarray, reference), _drive(policy)


def test_a_rollout_through_the_env_is_rollout_batch(driven):
    reference, ((positions0, goals), (info, _, _, positions, _)) = driven
    np.testing.assert_array_equal(positions0, reference.positions[:, 0])
    np.testing.assert_array_equal(goals, reference.goals)
    np.testing.assert_array_equal(positions, reference.positions[:, 1:])
    for name, per_step in reference.steps.items():  # coverage, collisions, near_collisions
        np.testing.assert_array_equal(info[name], per_step[:, 1:], name)


def test_rewards_are_eq_17_on_the_lsap_and_the_episode_ends_at_the_horizon(driven):
    _, ((_, goals), (info, rewards, dones, positions, assignment)) = driven
    assert rewards.shape == dones.shape == (len(KEYS), WORLD.horizon, WORLD.n_agents)
    assert not dones[:, :-1].any() and dones[:, -1].all()
    assert info["solver_converged"].all()
    for b in range(len(KEYS)):
        for t in range(WORLD.horizon):
            cost = np.linalg.norm(positions[b, t][:, None] - goals[b][None], axis=-1)
            rows, cols = linear_sum_assignment(cost)
            chosen = cost[np.arange(WORLD.n_agents), assignment[b, t]]
            assert sorted(assignment[b, t]) == list(range(WORLD.n_agents))
            assert chosen.sum() == pytest.approx(cost[rows, cols].sum(), abs=1e-3)
            expected = metrics.reward(
                positions[b, t], goals[b], assignment[b, t], WORLD.radius, ENV.alpha, ENV.beta
            )
            np.testing.assert_allclose(rewards[b, t], expected, rtol=1e-5, atol=1e-7)


def test_specs_describe_what_reset_and_step_return():
    observations, state = jax.jit(ENV.reset)(KEYS[0])
    for array, spec in zip(observations, ENV.observation_spec()):
        assert array.shape == spec.shape and array.dtype == spec.dtype
        assert (array >= spec.low).all() and (array <= spec.high).all()
    spec = ENV.action_spec()
    assert spec.shape == (WORLD.n_agents, 2) and spec.high == WORLD.max_speed
    actions = jax.random.uniform(KEYS[1], spec.shape, minval=spec.low, maxval=spec.high)
    _, after, rewards, dones, _ = jax.jit(ENV.step)(KEYS[2], state, actions)
    assert rewards.shape == dones.shape == (WORLD.n_agents,) and int(after.world.t) == 1
    graph = graphs_tuple(observations.observation, observations.neighbors)
    assert int(jnp.sum(graph.n_edge)) == WORLD.n_agents * WORLD.k


def test_auto_reset_starts_the_next_episode_in_the_step_that_ends_one():
    """Two episodes through `Env(auto_reset=True)`: its first T steps are the plain env's;
    the T-th returns `reset` of its key (t = 0) and keeps the ended state's observations;
    the next step continues the new episode."""
    env = Env(WORLD, auto_reset=True)
    horizon = WORLD.horizon
    actions = 0.3 * jax.random.normal(KEYS[0], (2 * horizon, WORLD.n_agents, 2))
    keys = jax.random.split(KEYS[1], 2 * horizon)

    def drive(env, steps):
        def body(state, inputs):
            key, action = inputs
            observations, state, rewards, dones, info = env.step(key, state, action)
            return state, (observations, state.world.t, rewards, dones, info)

        return jax.lax.scan(body, env.reset(KEYS[2])[1], (keys[:steps], actions[:steps]))[1]

    auto = jax.tree.map(np.asarray, jax.jit(lambda: drive(env, 2 * horizon))())
    plain = jax.tree.map(np.asarray, jax.jit(lambda: drive(ENV, horizon))())
    observations, t, rewards, dones, info = auto
    np.testing.assert_array_equal(t[: horizon - 1], plain[1][:-1])  # 1 .. T-1, then t = 0
    assert t[horizon - 1] == 0 and list(t[horizon:]) == list(range(1, horizon)) + [0]
    np.testing.assert_array_equal(rewards[:horizon], plain[2])
    assert dones[horizon - 1].all() and dones[2 * horizon - 1].all()
    assert not dones[: horizon - 1].any() and not dones[horizon : 2 * horizon - 1].any()
    ended = jax.tree.map(lambda a: a[horizon - 1], info["terminal_observation"])
    np.testing.assert_array_equal(ended.observation, plain[0].observation[horizon - 1])
    fresh, _ = jax.jit(ENV.reset)(keys[horizon - 1])
    np.testing.assert_array_equal(observations.observation[horizon - 1], fresh.observation)
    np.testing.assert_array_equal(
        observations.observation[: horizon - 1], plain[0].observation[:-1]
    )

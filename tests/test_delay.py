"""Communication delay (docs/design.md §8): comm_interval = 0 is the GNN policy as it was,
and with a delay a robot acts only on what has had the rounds to reach it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from umpjax.policies import gnn, graph_filter, policies
from umpjax.sim import world
from umpjax.sim.world import State, WorldParams

N, T = 6, 12
# Robot i receives from robot i+1 only (robot 5 from robot 4): robot 0 is h hops
# downstream of robot h.
CHAIN = jnp.array([[1], [2], [3], [4], [5], [4]], jnp.int32)


@pytest.fixture(scope="module", params=graph_filter.AGGREGATIONS)
def actor(request):
    """The actor with each shift: eq. 14's sum, the edge and the attention messages."""
    module = gnn.Actor(
        features=8,
        filter_taps=3,
        num_layers=2,
        mlp_layers=1,
        mlp_features=8,
        aggregation=request.param,
    )
    graph = world.graphs_tuple(jnp.zeros((N, 6)), CHAIN)
    return module, module.init(jax.random.PRNGKey(0), graph)


def _actions(policy, observations):
    """Actions (T, N, 2) of `policy` on the chain, fed observations (T, N, 6) step by step."""
    state = State(jnp.zeros((N, 2)), jnp.zeros((N, 2)), jnp.zeros((N, 2)), 0, True)

    def step(carry, inputs):
        t, obs = inputs
        sensing = world.Sensing(obs, CHAIN, CHAIN)
        carry, action, _ = policy.act(carry, state._replace(t=t), sensing, None)
        return carry, action

    carry = policy.init(state, world.Sensing(observations[0], CHAIN, CHAIN))
    return jax.jit(lambda o: jax.lax.scan(step, carry, (jnp.arange(T), o))[1])(observations)


def test_last_taps_equal_to_the_taps_of_now_give_the_network_unchanged(actor):
    """The delayed filter's plumbing: fed this step's own taps as the last step's, the
    actor is the plain actor exactly, at a round (the shift of taps 0..K-2 is taps 1..K-1)
    and between rounds (the held taps are taps 1..K-1)."""
    module, params = actor
    graph = world.graphs_tuple(jax.random.normal(jax.random.PRNGKey(1), (N, 6)), CHAIN)
    plain, used = module.apply(params, graph, mutable=["intermediates"])
    taps = jnp.stack(
        [used["intermediates"]["gnn"][f"layer_{i}"]["filter"]["taps"][0] for i in (0, 1)]
    )
    for fresh in (True, False):
        np.testing.assert_array_equal(module.apply(params, graph, (taps, jnp.array(fresh))), plain)
    np.testing.assert_array_equal(module.apply(params, graph), plain)


def test_comm_interval_zero_is_the_policy_of_today(actor):
    module, params = actor
    observations = jax.random.normal(jax.random.PRNGKey(2), (T, N, 6))
    np.testing.assert_array_equal(
        _actions(policies.delayed(module, params, WorldParams().comm_steps), observations),
        _actions(policies.learned(module.apply, params), observations),
    )


def _first_change(policy, j, t_changed):
    """First step at which each robot's action changes when robot j's observation changes
    from step t_changed on (T: never)."""
    observations = jax.random.normal(jax.random.PRNGKey(2), (T, N, 6))
    changed = observations.at[t_changed:, j].add(1.0)
    differs = np.any(np.asarray(_actions(policy, observations) != _actions(policy, changed)), -1)
    return [int(np.argmax(d)) if d.any() else T for d in differs.T]


@pytest.mark.parametrize("comm_interval", [0.2, 0.3])
def test_a_robot_acts_on_information_that_had_the_rounds_to_reach_it(actor, comm_interval):
    """Robot 3's observation changes at t = 1: robot 3 acts on it at once (its own
    observation is fresh); a robot h hops downstream first acts on it at the h-th round
    after t = 1 (rounds at multiples of comm_steps; a round sends the taps of the step
    before it), never earlier; robots 4 and 5, which do not receive from robot 3, never."""
    module, params = actor
    m = WorldParams(comm_interval=comm_interval).comm_steps
    first_round = -(-2 // m) * m  # the first round at a step >= t + 1 = 2
    expected = [first_round + (h - 1) * m for h in (3, 2, 1)] + [1, T, T]
    assert _first_change(policies.delayed(module, params, m), j=3, t_changed=1) == expected
    # without delay the 4-hop receptive field (L (K - 1)) sees it within the step
    assert _first_change(policies.delayed(module, params, 0), j=3, t_changed=1) == [1] * 4 + [
        T,
        T,
    ]

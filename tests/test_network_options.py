"""The network's options beyond eq. 14 (docs/design.md §8): the edge-conditioned shift
(`network.aggregation="edge"`), the attention shift (`"attention"`) and the time feature
(`network.time_feature`)."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from umpjax.policies import gnn, graph_filter
from umpjax.policies.network_params import NetworkParams
from umpjax.sim.world import WorldParams, graphs_tuple, reset, sense

SMALL = dict(features=16, filter_taps=3, num_layers=2, mlp_layers=2, mlp_features=32)
WORLD = WorldParams(n_agents=12, density=1.0, horizon=20)


@pytest.fixture(scope="module")
def scene():
    states = jax.vmap(lambda k: reset(k, WORLD))(jax.random.split(jax.random.PRNGKey(3), 2))
    sensing = jax.vmap(lambda s: sense(s, WORLD))(states)
    return states, sensing


def test_edge_offsets_are_sender_minus_receiver(scene):
    states, sensing = scene
    graph = graphs_tuple(sensing.observation, sensing.neighbors)
    x = np.asarray(states.positions).reshape(-1, 2)
    expected = x[np.asarray(graph.senders)] - x[np.asarray(graph.receivers)]
    np.testing.assert_allclose(graph_filter.edge_offsets(graph), expected, atol=1e-6)


def _apply(actor, graph, seed=0):
    params = actor.init(jax.random.PRNGKey(seed), graph)
    return np.asarray(actor.apply(params, graph))


def test_the_offset_projection_is_the_dense_layer_it_replaces():
    """`OffsetProjection` has nn.Dense's parameter (name, shape, init) and its numbers:
    the values, the gradient in the kernel and in the offsets (what APG differentiates
    through)."""
    e = jax.random.normal(jax.random.PRNGKey(4), (300, 2)) * 3.0
    dense = nn.Dense(16, use_bias=False)
    projection = graph_filter.OffsetProjection(16)
    params = dense.init(jax.random.PRNGKey(5), e)
    assert jax.tree.map(jnp.shape, projection.init(jax.random.PRNGKey(5), e)) == jax.tree.map(
        jnp.shape, params
    )
    np.testing.assert_array_equal(
        projection.init(jax.random.PRNGKey(5), e)["params"]["kernel"], params["params"]["kernel"]
    )
    weights = jax.random.normal(jax.random.PRNGKey(6), (300, 16))

    def loss(module, params, e):
        return jnp.sum(jnp.tanh(module.apply(params, e)) * weights)

    np.testing.assert_allclose(projection.apply(params, e), dense.apply(params, e), rtol=1e-6)
    got = jax.grad(lambda p, x: loss(projection, p, x), argnums=(0, 1))(params, e)
    want = jax.grad(lambda p, x: loss(dense, p, x), argnums=(0, 1))(params, e)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=r"offsets of shape \(300, 3\), not \(..., 2\)"):
        projection.apply(params, jnp.zeros((300, 3)))


def test_edge_messages_tell_which_neighbour_sent_what(scene):
    """Eq. 14's sum S Y cannot tell which neighbour sent what; the edge shift pairs each
    message with its sender's offset: exchanging the offsets of a robot's two nearest
    neighbours changes what that robot receives, and only that robot."""
    _, sensing = scene
    graph = graphs_tuple(sensing.observation[0], sensing.neighbors[0])
    y = jax.random.normal(jax.random.PRNGKey(1), (graph.nodes.shape[0], 8))
    shift = graph_filter.EdgeMessages(8)
    offsets = graph_filter.edge_offsets(graph)
    params = shift.init(jax.random.PRNGKey(2), y, graph.senders, graph.receivers, offsets)
    out = shift.apply(params, y, graph.senders, graph.receivers, offsets)
    # Robot 0's in-edges are 0..k-1; exchange the offsets of its first two senders.
    swapped = offsets.at[0].set(offsets[1]).at[1].set(offsets[0])
    out_swapped = shift.apply(params, y, graph.senders, graph.receivers, swapped)
    assert not np.allclose(out[0], out_swapped[0])
    np.testing.assert_array_equal(out[1:], out_swapped[1:])


def test_attention_weighs_each_receivers_messages_to_one(scene):
    """The weights over a robot's in-edges sum to one per head: when every message is the
    same, every robot receives exactly it, whatever its queries and keys."""
    _, sensing = scene
    graph = graphs_tuple(sensing.observation[0], sensing.neighbors[0])
    y = jax.random.normal(jax.random.PRNGKey(1), (graph.nodes.shape[0], 8))
    offsets = graph_filter.edge_offsets(graph)
    shift = graph_filter.AttentionMessages(8)
    params = shift.init(jax.random.PRNGKey(2), y, graph.senders, graph.receivers, offsets)
    # Every message σ(b): W = V = 0, the queries and keys as initialized.
    bias = jnp.linspace(-1.0, 2.0, 8)
    zeros = lambda tree: jax.tree_util.tree_map(jnp.zeros_like, tree)  # noqa: E731
    params["params"]["W"] = {"kernel": zeros(params["params"]["W"]["kernel"]), "bias": bias}
    params["params"]["V"] = zeros(params["params"]["V"])
    out = shift.apply(params, y, graph.senders, graph.receivers, offsets)
    expected = np.broadcast_to(np.asarray(graph_filter.default_activation(bias)), out.shape)
    np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-6)


def test_attention_is_the_softmax_of_queries_and_keys(scene):
    """One robot's message, against a direct computation of α_ij and σ(Y_j W + e_ij V + b);
    exchanging the offsets of its two nearest neighbours changes what it receives, and only
    what it receives."""
    _, sensing = scene
    graph = graphs_tuple(sensing.observation[0], sensing.neighbors[0])
    y = jax.random.normal(jax.random.PRNGKey(1), (graph.nodes.shape[0], 8))
    offsets = graph_filter.edge_offsets(graph)
    shift = graph_filter.AttentionMessages(8)
    params = shift.init(jax.random.PRNGKey(2), y, graph.senders, graph.receivers, offsets)
    out = shift.apply(params, y, graph.senders, graph.receivers, offsets)
    p = jax.tree_util.tree_map(np.asarray, params["params"])
    y, offsets, senders = np.asarray(y), np.asarray(offsets), np.asarray(graph.senders)
    i, edges = 5, np.flatnonzero(np.asarray(graph.receivers) == 5)
    heads, width = shift.heads, 8 // shift.heads
    sent = y[senders[edges]]
    values = np.asarray(
        graph_filter.default_activation(
            sent @ p["W"]["kernel"] + p["W"]["bias"] + offsets[edges] @ p["V"]["kernel"]
        )
    )
    keys = sent @ p["K"]["kernel"] + offsets[edges] @ p["P"]["kernel"]
    logits = ((y[i] @ p["Q"]["kernel"]) * keys).reshape(len(edges), heads, width).sum(-1)
    alpha = np.exp(logits / np.sqrt(width))
    alpha /= alpha.sum(0, keepdims=True)
    expected = (values.reshape(len(edges), heads, width) * alpha[..., None]).sum(0).ravel()
    np.testing.assert_allclose(out[i], expected, rtol=1e-4, atol=1e-5)
    swapped = offsets.copy()
    swapped[[0, 1]] = offsets[[1, 0]]
    out_swapped = shift.apply(params, y, graph.senders, graph.receivers, swapped)
    assert not np.allclose(out[0], out_swapped[0])
    np.testing.assert_array_equal(out[1:], out_swapped[1:])


@pytest.mark.parametrize("aggregation", ["edge", "attention"])
def test_message_network_batched_equals_single(scene, aggregation):
    """Simulations batched into one GraphsTuple give the outputs of each alone."""
    _, sensing = scene
    actor = gnn.Actor(**SMALL, aggregation=aggregation)
    batched = graphs_tuple(sensing.observation, sensing.neighbors)
    params = actor.init(jax.random.PRNGKey(0), batched)
    both = np.asarray(actor.apply(params, batched)).reshape(2, WORLD.n_agents, 2)
    for b in range(2):
        alone = graphs_tuple(sensing.observation[b], sensing.neighbors[b])
        np.testing.assert_allclose(actor.apply(params, alone), both[b], atol=1e-5)


def test_time_feature_reads_each_simulations_step(scene):
    _, sensing = scene
    t = jnp.array([0, 10], jnp.int32)
    graph = graphs_tuple(sensing.observation, sensing.neighbors, t)
    timed = graph_filter.with_time(graph, WORLD.horizon)
    n = WORLD.n_agents
    np.testing.assert_array_equal(timed.nodes[:, :-1], graph.nodes)
    np.testing.assert_array_equal(timed.nodes[:n, -1], 0.0)
    np.testing.assert_array_equal(timed.nodes[n:, -1], 0.5)
    # No globals (an init, a shape): t = 0.
    plain = graph_filter.with_time(
        graphs_tuple(sensing.observation, sensing.neighbors), WORLD.horizon
    )
    np.testing.assert_array_equal(plain.nodes[:, -1], 0.0)


def test_time_feature_changes_the_action_and_only_with_the_option(scene):
    _, sensing = scene
    at = lambda t: graphs_tuple(sensing.observation[0], sensing.neighbors[0], jnp.array(t))  # noqa: E731
    timed = gnn.Actor(**SMALL, time_feature=True, horizon=WORLD.horizon)
    params = timed.init(jax.random.PRNGKey(0), at(0))
    assert params["params"]["gnn"]["readin"]["dense_0"]["kernel"].shape[0] == 15
    assert not np.allclose(timed.apply(params, at(0)), timed.apply(params, at(15)))
    plain = gnn.Actor(**SMALL)
    plain_params = plain.init(jax.random.PRNGKey(0), at(0))
    np.testing.assert_array_equal(
        plain.apply(plain_params, at(0)), plain.apply(plain_params, at(15))
    )


def test_network_params_build_networks_with_the_options():
    network = NetworkParams(**SMALL, aggregation="edge", time_feature=True)
    actor = network.actor(0.5, horizon=40)
    assert (actor.aggregation, actor.time_feature, actor.horizon) == ("edge", True, 40)
    critic = network.twin_critic(horizon=40)
    assert (critic.aggregation, critic.time_feature, critic.horizon) == ("edge", True, 40)
    # An older config without the fields: eq. 14 and no time.
    old = NetworkParams.from_config(SMALL)
    assert (old.actor().aggregation, old.actor().time_feature) == (
        "sum",
        False,
    )


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("aggregation", "max", "network.aggregation='max': must be one of sum, edge, attention"),
        ("time_feature", "yes", "network.time_feature='yes': must be True or False"),
    ],
)
def test_bad_options_are_one_line(field, value, message):
    with pytest.raises(ValueError, match=message):
        NetworkParams(**{field: value})


def test_attention_needs_features_its_heads_divide():
    with pytest.raises(
        ValueError,
        match="network.features=66: network.aggregation='attention' needs a multiple of its 4",
    ):
        NetworkParams(features=66, aggregation="attention")
    NetworkParams(features=66, aggregation="edge")


def test_a_memory_network_starts_as_the_memoryless_one_and_then_remembers(scene):
    """`network.memory` = H: at its initial weights (the read-back W_r at zero) the actor is
    the memoryless actor exactly, at any state h; once W_r is not zero, what a robot does
    depends on what it saw before (h' = GRU(h, z)), and h = 0 is the memoryless actor
    again."""
    _, sensing = scene
    graph = graphs_tuple(sensing.observation, sensing.neighbors)
    plain = gnn.Actor(**SMALL)
    remembering = gnn.Actor(**SMALL, memory=4)
    params = remembering.init(jax.random.PRNGKey(0), graph)
    shared = {
        "params": {
            "gnn": {
                k: v for k, v in params["params"]["gnn"].items() if k not in ("memory", "recall")
            }
        }
    }
    expected = plain.apply(shared, graph)
    hidden = jax.random.normal(jax.random.PRNGKey(1), (graph.nodes.shape[0], 4))
    action, new_hidden = remembering.apply(params, graph, hidden=hidden)
    np.testing.assert_array_equal(action, expected)
    np.testing.assert_array_equal(remembering.apply(params, graph), expected)
    assert new_hidden.shape == hidden.shape and not np.allclose(new_hidden, hidden)
    recall = params["params"]["gnn"]["recall"]["kernel"]
    params["params"]["gnn"]["recall"]["kernel"] = jnp.ones_like(recall)
    moved, _ = remembering.apply(params, graph, hidden=hidden)
    assert not np.allclose(moved, expected)
    np.testing.assert_array_equal(remembering.apply(params, graph, hidden=0 * hidden)[0], expected)


def test_a_memory_policy_carries_each_robots_state_through_a_rollout():
    from umpjax.policies import policies
    from umpjax.policies.rollout import rollout_batch

    world = WorldParams(n_agents=6, density=1.0, horizon=6)
    actor = gnn.Actor(**SMALL, memory=4)
    state = reset(jax.random.PRNGKey(0), world)
    graph = graphs_tuple(sense(state, world).observation, sense(state, world).neighbors)
    params = actor.init(jax.random.PRNGKey(0), graph)
    policy = policies.actor_policy(actor, params)
    assert policy.init(state, sense(state, world)).shape == (6, 4)
    keys = jax.random.split(jax.random.PRNGKey(2), 2)
    plain_params = {
        "params": {
            "gnn": {
                k: v for k, v in params["params"]["gnn"].items() if k not in ("memory", "recall")
            }
        }
    }
    plain = policies.actor_policy(gnn.Actor(**SMALL), plain_params)
    # W_r at zero: the memory changes nothing, delayed or not
    for comm_steps in (0, 2):
        memory_run = rollout_batch(policies.delayed(actor, params, comm_steps), keys, world)
        plain_run = rollout_batch(
            policies.delayed(gnn.Actor(**SMALL), plain_params, comm_steps), keys, world
        )
        np.testing.assert_array_equal(memory_run.coverage, plain_run.coverage)
    assert plain.init(state, sense(state, world)) == ()

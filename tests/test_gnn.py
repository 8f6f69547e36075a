"""Tests for umpjax.policies.gnn (tiny sizes; every jitted function is compiled once per module)."""

import chex
import jax
import jax.numpy as jnp
import jraph
import numpy as np
import optax
import pytest

from umpjax.policies import gnn, graph_filter
from umpjax.policies.network_params import NetworkParams

F_IN = 14
SMALL = dict(features=16, filter_taps=3, num_layers=2, mlp_layers=2, mlp_features=32)


# --------------------------------------------------------------------------------------
# graph helpers (the world module's convention: robot i receives from its k nearest)
# --------------------------------------------------------------------------------------
def make_graph(nodes, senders, receivers):
    """Single-sim GraphsTuple; edges re-sorted by receiver (stable)."""
    senders = np.asarray(senders, np.int32)
    receivers = np.asarray(receivers, np.int32)
    order = np.argsort(receivers, kind="stable")
    return jraph.GraphsTuple(
        nodes=jnp.asarray(nodes, jnp.float32),
        edges=None,
        senders=jnp.asarray(senders[order]),
        receivers=jnp.asarray(receivers[order]),
        n_node=jnp.asarray([len(nodes)], jnp.int32),
        n_edge=jnp.asarray([len(senders)], jnp.int32),
        globals=None,
    )


def knn_graph(seed, n, k=3, f_in=F_IN, width=3.0):
    """Random points; robot i receives from its k nearest other robots."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, width, size=(n, 2))
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    nbr = np.argsort(d, axis=1)[:, :k]
    senders = nbr.reshape(-1)
    receivers = np.repeat(np.arange(n), k)
    nodes = rng.normal(size=(n, f_in))
    return make_graph(nodes, senders, receivers)


def chain_graph(n, f_in=F_IN, seed=0):
    """k=1 path: node i receives from i+1 (i < n-1); node n-1 receives from n-2.

    So node j is exactly j hops from node 0 in the receive direction.
    """
    senders = [i + 1 for i in range(n - 1)] + [n - 2]
    receivers = list(range(n))
    nodes = np.random.default_rng(seed).normal(size=(n, f_in))
    return make_graph(nodes, senders, receivers)


def permute_graph(graph, perm):
    """New node a is old node perm[a]; edges relabelled and re-sorted by receiver."""
    perm = np.asarray(perm)
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    s = inv[np.asarray(graph.senders)]
    r = inv[np.asarray(graph.receivers)]
    return make_graph(np.asarray(graph.nodes)[perm], s, r)


def init_params(model, key, *args):
    """``model.init`` compiled without XLA backend optimisation.

    Init runs once, and its RNG-heavy program compiles ~3x faster at -O0 (≈2 s instead of
    ≈7 s CPU for the twin critic); ``apply`` is always compiled normally.
    """
    lowered = jax.jit(model.init).lower(key, *args)
    try:
        compiled = lowered.compile({"xla_backend_optimization_level": 0})
    except Exception:  # option unknown to this XLA: plain compile
        compiled = lowered.compile()
    return compiled(key, *args)


# --------------------------------------------------------------------------------------
# fixtures: one init + one jit per model
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def graph():
    return knn_graph(0, 12)


@pytest.fixture(scope="module")
def actor(graph):
    model = gnn.Actor(**SMALL, max_speed=0.5)
    params = init_params(model, jax.random.PRNGKey(0), graph)
    return model, params, jax.jit(model.apply)


@pytest.fixture(scope="module")
def twin(graph):
    model = gnn.TwinCritic(**SMALL)
    actions = jnp.zeros((graph.nodes.shape[0], 2))
    params = init_params(model, jax.random.PRNGKey(2), graph, actions)
    return model, params, jax.jit(model.apply)


@pytest.fixture(scope="module")
def critic(twin):
    """A single Critic whose params are the first twin's (saves an init compile)."""
    model = gnn.Critic(**SMALL)
    params = {"params": jax.tree.map(lambda x: x[0], twin[1]["params"]["critics"])}
    return model, params, jax.jit(model.apply)


# --------------------------------------------------------------------------------------
# tests
# --------------------------------------------------------------------------------------
def test_graph_shift_matches_dense_adjacency(graph):
    n = graph.nodes.shape[0]
    s_mat = np.zeros((n, n))
    s_mat[np.asarray(graph.receivers), np.asarray(graph.senders)] = 1.0  # S_ij = 1 iff j ∈ N_i
    z = np.asarray(graph.nodes)
    taps = graph_filter.graph_filter_taps(graph.nodes, graph.senders, graph.receivers, 3)
    np.testing.assert_allclose(taps[0], z, rtol=1e-6)
    np.testing.assert_allclose(taps[1], s_mat @ z, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(taps[2], s_mat @ s_mat @ z, rtol=1e-5, atol=1e-5)


def test_permutation_equivariance(actor, graph):
    _, params, apply = actor
    perm = np.random.default_rng(1).permutation(graph.nodes.shape[0])
    out = apply(params, graph)
    out_perm = apply(params, permute_graph(graph, perm))
    np.testing.assert_allclose(out_perm, np.asarray(out)[perm], rtol=1e-4, atol=1e-6)


def test_receptive_field(actor):
    """L=2 layers, K=3 taps: exactly L(K-1) = 4 hops (the actor's squash is pointwise)."""
    _, params, apply = actor
    hops = SMALL["num_layers"] * (SMALL["filter_taps"] - 1)
    g = chain_graph(hops + 4)
    base = np.asarray(apply(params, g))

    def perturbed(j):
        return np.asarray(apply(params, g._replace(nodes=g.nodes.at[j].add(3.0))))

    far = perturbed(hops + 1)  # hops + 1 away from node 0: invisible to it, exactly
    np.testing.assert_array_equal(far[0], base[0])
    assert not np.allclose(far[hops + 1], base[hops + 1])  # but it does change itself
    edge = perturbed(hops)  # exactly L(K-1) hops away: visible
    assert np.max(np.abs(edge[0] - base[0])) > 1e-7
    # and every robot within the field sees it: node j is (hops - j) hops from `hops`
    assert all(np.max(np.abs(edge[j] - base[j])) > 1e-7 for j in range(hops + 1))


def test_actor_output_norm_bounded(actor, graph):
    _, params, apply = actor
    for scale in (1.0, 1e3, 1e6):
        u = apply(params, graph._replace(nodes=graph.nodes * scale))
        assert u.shape == (graph.nodes.shape[0], 2)
        assert bool(jnp.all(jnp.isfinite(u)))
        assert float(jnp.max(jnp.linalg.norm(u, axis=-1))) <= 0.5 + 1e-6


@jax.jit
def _squash_checks(v, r):
    def f(x):
        return gnn.radial_squash(x, 0.5)

    u = f(v)
    jac = jax.vmap(jax.jacfwd(f))(v)
    grad = jax.grad(lambda x: jnp.sum(f(x) ** 2))(v)
    ratio = gnn.radial_squash(r, 1.0)[:, 0] / r[:, 0]
    return u, jac, grad, ratio


def test_radial_squash_smooth():
    v = jnp.array([[0.0, 0.0], [1e-5, -2e-5], [3.0, 4.0], [1e8, 0.0]])
    # just below / above the Taylor / exact switch at |v| = 1e-3
    r = jnp.array([[1e-3 * (1 - 1e-4), 0.0], [1e-3 * (1 + 1e-4), 0.0]])
    u, jac, grad, ratio = _squash_checks(v, r)
    np.testing.assert_allclose(u[0], 0.0)
    np.testing.assert_allclose(u[1], 0.5 * v[1], rtol=1e-6)  # ≈ linear near 0
    np.testing.assert_allclose(u[2], 0.5 * np.tanh(5.0) * np.array([0.6, 0.8]), rtol=1e-6)
    np.testing.assert_allclose(u[3], [0.5, 0.0], rtol=1e-6)
    assert bool(jnp.all(jnp.isfinite(jac))) and bool(jnp.all(jnp.isfinite(grad)))
    np.testing.assert_allclose(jac[0], 0.5 * np.eye(2), rtol=1e-6)
    np.testing.assert_allclose(ratio[0], ratio[1], rtol=1e-6)  # continuous at the switch


def test_critic_shape(critic, graph):
    _, params, apply = critic
    n = graph.nodes.shape[0]
    actions = jax.random.normal(jax.random.PRNGKey(4), (n, 2)) * 0.3
    q = apply(params, graph, actions)
    chex.assert_shape(q, (n,))
    assert bool(jnp.all(jnp.isfinite(q)))
    # depends on the action
    assert not np.allclose(apply(params, graph, actions + 0.2), q)
    # input width = obs + action
    assert params["params"]["gnn"]["readin"]["dense_0"]["kernel"].shape[0] == F_IN + 2


def test_twin_critics_independent(twin, critic, graph):
    _, params, apply = twin
    n = graph.nodes.shape[0]
    actions = jax.random.normal(jax.random.PRNGKey(5), (n, 2)) * 0.3
    q = apply(params, graph, actions)
    chex.assert_shape(q, (2, n))
    assert not np.allclose(q[0], q[1])
    k = params["params"]["critics"]["gnn"]["layer_0"]["filter"]["H"]["kernel"]
    assert k.shape == (2, 3 * SMALL["features"], SMALL["features"])
    assert not np.allclose(k[0], k[1])
    # each slice is a plain Critic (the `critic` fixture holds slice 0)
    np.testing.assert_allclose(critic[2](critic[1], graph, actions), q[0], rtol=1e-5, atol=1e-6)


def test_actor_critic_share_nothing(actor, critic):
    pa = jax.tree_util.tree_leaves(actor[1])
    pc = jax.tree_util.tree_leaves(critic[1])
    assert all(a is not c for a in pa for c in pc)


def test_batched_equals_single(actor):
    _, params, apply = actor
    # same size as the fixture graph so that only the batched call compiles anew
    g1, g2 = knn_graph(10, 12), knn_graph(11, 12)
    batched = jraph.batch([g1, g2])
    out = apply(params, batched)
    chex.assert_shape(out, (24, 2))
    np.testing.assert_allclose(out[:12], apply(params, g1), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(out[12:], apply(params, g2), rtol=1e-5, atol=1e-7)
    assert not np.allclose(out[:12], out[12:])


def test_padded_graph_real_nodes_unchanged(actor):
    _, params, apply = actor
    g = knn_graph(12, 12)
    padded = jraph.pad_with_graphs(g, n_node=16, n_edge=44, n_graph=2)
    out = apply(params, padded)
    np.testing.assert_allclose(out[:12], apply(params, g), rtol=1e-5, atol=1e-7)


def test_adam_lowers_mse(actor, graph):
    model, params, _ = actor
    n = graph.nodes.shape[0]
    target = gnn.radial_squash(jax.random.normal(jax.random.PRNGKey(6), (n, 2)), 0.5)
    opt = optax.adam(1e-3)

    def loss_fn(p):
        return jnp.mean(jnp.sum((model.apply(p, graph) - target) ** 2, axis=-1))

    @jax.jit
    def train(p):
        def step(carry, _):
            p, s = carry
            loss, g = jax.value_and_grad(loss_fn)(p)
            upd, s = opt.update(g, s, p)
            return (optax.apply_updates(p, upd), s), loss

        (p, _), losses = jax.lax.scan(step, (p, opt.init(p)), None, length=40)
        return losses, loss_fn(p)

    losses, final = train(params)
    assert bool(jnp.all(jnp.isfinite(losses)))
    assert float(final) < 0.5 * float(losses[0])


def test_network_params_build_the_papers_shapes():
    cfg = NetworkParams(features=128, filter_taps=3, num_layers=5, mlp_layers=3, mlp_features=256)
    actor = cfg.actor(max_speed=0.5)
    critic = cfg.critic()
    twin = cfg.twin_critic()
    assert (actor.features, actor.filter_taps, actor.num_layers, actor.max_speed) == (
        128,
        3,
        5,
        0.5,
    )
    g = knn_graph(0, 6)
    a = jnp.zeros((6, 2))
    pa = jax.eval_shape(actor.init, jax.random.PRNGKey(0), g)["params"]["gnn"]
    assert set(pa) == {"readin", "readout"} | {f"layer_{i}" for i in range(5)}
    assert pa["layer_0"]["filter"]["H"]["kernel"].shape == (3 * 128, 128)
    mlp = pa["layer_0"]["mlp"]
    assert [mlp[f"dense_{i}"]["kernel"].shape for i in range(3)] == [
        (128, 256),
        (256, 256),
        (256, 128),
    ]
    assert pa["readin"]["dense_0"]["kernel"].shape == (F_IN, 256)
    assert pa["readout"]["dense_2"]["kernel"].shape == (256, 2)
    pc = jax.eval_shape(critic.init, jax.random.PRNGKey(0), g, a)["params"]["gnn"]
    assert pc["readin"]["dense_0"]["kernel"].shape == (F_IN + 2, 256)
    assert pc["readout"]["dense_2"]["kernel"].shape == (256, 1)
    pt = jax.eval_shape(twin.init, jax.random.PRNGKey(0), g, a)["params"]["critics"]["gnn"]
    assert pt["readout"]["dense_2"]["kernel"].shape == (2, 256, 1)
    with pytest.raises(ValueError, match="network.feature: no such config field"):
        NetworkParams.from_config(dict(feature=8))

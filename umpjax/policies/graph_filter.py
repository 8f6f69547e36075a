"""The layers of the graph neural network (paper §III-A, eq. 14–15): the graph shift and
filter, its message variants, the local MLPs and one residual GNN layer; `umpjax.policies.gnn`
stacks them into the actor and the critics.

Graph convention (produced by ``umpjax.sim.world``)
-----------------------------------------------
A ``jraph.GraphsTuple`` with

* ``nodes``: ``(total_nodes, F_in)`` float32, the per-robot observations
  (``F_in = 2 (1 + 2k) = 14`` for ``k = 3``);
* ``senders`` / ``receivers``: ``(total_edges,)`` int32, a directed kNN graph: robot
  ``i`` *receives* from its ``k`` nearest other robots. Edges are grouped by receiver in
  ascending order (``receivers`` sorted); no self loops;
* ``n_node`` / ``n_edge``: ``(n_graphs,)``; several simulations are batched into one
  tuple with node offsets, exactly like ``jraph.batch``;
* ``edges = globals = None``.

The adjacency is ``S_ij = 1`` iff ``j ∈ N_i`` (an edge ``j -> i``), so the graph shift is

    (S Z)_i = Σ_{edges j->i} Z_j = segment_sum(Z[senders], receivers, total_nodes).

Because edges never cross simulations, a batched tuple gives exactly the outputs of
running each simulation alone.
"""

from __future__ import annotations

from collections.abc import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import jraph

Array = jax.Array
Activation = Callable[[Array], Array]


def default_activation(x: Array) -> Array:
    """σ used throughout: leaky ReLU with negative slope 0.2."""
    return nn.leaky_relu(x, negative_slope=0.2)


def _scaled_lecun(scale: float) -> nn.initializers.Initializer:
    """LeCun-normal init with the variance multiplied by ``scale``."""
    return nn.initializers.variance_scaling(scale, "fan_in", "truncated_normal")


# --------------------------------------------------------------------------------------
# graph shift and filter (eq. 14)
# --------------------------------------------------------------------------------------
def graph_shift(z: Array, senders: Array, receivers: Array) -> Array:
    """One application of the adjacency: ``(S Z)_i = Σ_{edges j->i} Z_j``.

    Args:
      z: ``(total_nodes, F)`` node features.
      senders, receivers: ``(total_edges,)`` int32, receivers sorted ascending.
    Returns:
      ``(total_nodes, F)``.
    """
    return jax.ops.segment_sum(
        z[senders], receivers, num_segments=z.shape[0], indices_are_sorted=True
    )


def graph_filter_taps(z: Array, senders: Array, receivers: Array, filter_taps: int) -> list[Array]:
    """``[S^0 Z, S^1 Z, ..., S^{K-1} Z]`` by repeated shifts (K = ``filter_taps``)."""
    taps = [z]
    for _ in range(filter_taps - 1):
        taps.append(graph_shift(taps[-1], senders, receivers))
    return taps


class GraphFilter(nn.Module):
    """Graph convolution, eq. 14: ``Ẑ = σ(Σ_{k=0}^{K-1} S^k Z H_k)``.

    ``H_k`` is dense ``F_in×features``; a single bias is shared by all taps. Implemented as
    one Dense over the concatenated taps ``[Z, SZ, …, S^{K-1}Z]`` (``(N, K·F)``), which is
    exactly ``Σ_k S^k Z H_k + b``.

    Call: ``(z (total_nodes, F), senders, receivers, delayed=None, edge_offsets=None) ->
    (total_nodes, features)``. ``delayed``: ``(last, fresh)`` for the delayed policy
    (``umpjax.policies.policies.delayed``), ``last`` ``(K, total_nodes, F)`` the taps this
    filter used at the last step and ``fresh`` a () bool, a communication round: then tap
    k ≥ 1 is the shift (the sum, or the messages of ``aggregation``) of the senders' tap
    k − 1 of the last step, each message made of what its sender held when it sent it and
    of where the receiver sees the sender now; between rounds the taps received at the
    last round are held. The taps used are sown as ``intermediates/taps``
    ``(K, total_nodes, F)``.
    """

    features: int
    filter_taps: int = 3
    activation: Activation = default_activation
    apply_activation: bool = True
    aggregation: str = "sum"

    @nn.compact
    def __call__(
        self,
        z: Array,
        senders: Array,
        receivers: Array,
        delayed: tuple[Array, Array] | None = None,
        edge_offsets: Array | None = None,
    ) -> Array:
        if self.filter_taps < 1:
            raise ValueError(f"filter_taps must be >= 1, got {self.filter_taps}")
        if self.aggregation in MESSAGES:
            messages = MESSAGES[self.aggregation](z.shape[-1], self.activation, name="messages")
            shift = lambda y: messages(y, senders, receivers, edge_offsets)  # noqa: E731
        else:
            shift = lambda y: graph_shift(y, senders, receivers)  # noqa: E731
        if delayed is None:
            taps = [z]
            for _ in range(self.filter_taps - 1):
                taps.append(shift(taps[-1]))
        else:
            last, fresh = delayed
            arrived = [shift(tap) for tap in last[:-1]]
            held = list(last[1:])
            taps = [z, *(jnp.where(fresh, a, h) for a, h in zip(arrived, held))]
        self.sow("intermediates", "taps", jnp.stack(taps))
        # eq. 14: Σ_k S^k Z H_k (+ one bias), stacked H = [H_0; H_1; ...; H_{K-1}].
        out = nn.Dense(self.features, name="H")(jnp.concatenate(taps, axis=-1))
        return self.activation(out) if self.apply_activation else out


def _offset_dot(e: Array, kernel: Array) -> Array:
    """``e V`` as ``nn.Dense`` computes it: one dot over the last axis of ``e``."""
    return jax.lax.dot_general(e, kernel, (((e.ndim - 1,), (0,)), ((), ())))


@jax.custom_vjp
def project_offsets(e: Array, kernel: Array) -> Array:
    """``e V`` for offsets ``e`` (…, 2) and ``V`` (2, F): the numbers of the dot, written
    as two products and a sum.

    XLA's CPU backend runs a dot whose contraction has 2 terms as a matrix product of its
    own that writes the (edges, F) result to memory: at 10⁶ robots the actor's four took
    a third of its time (a profile of the action alone). Written out, the products fuse
    into the loop that reads them (the messages'). Summed in the order of the dot
    (``e_y V_y + e_x V_x``), they gave the dot's numbers to the bit on the 2-core x86 CPU
    of docs/experiments.md (tests compare within float32 rounding); the gradient is the
    dot's own (its transposes), so training runs the same numbers as with ``nn.Dense``.
    """
    return e[..., 1:2] * kernel[1] + e[..., 0:1] * kernel[0]


def _project_forward(e, kernel):
    return project_offsets(e, kernel), (e, kernel)


def _project_backward(residuals, cotangent):
    return jax.vjp(_offset_dot, *residuals)[1](cotangent)


project_offsets.defvjp(_project_forward, _project_backward)


class OffsetProjection(nn.Module):
    """``nn.Dense(features, use_bias=False)`` on edge offsets (…, 2), the same parameter
    (``kernel`` (2, features), the same init) computed by `project_offsets`.

    Call: ``(e (…, 2)) -> (…, features)``.
    """

    features: int

    @nn.compact
    def __call__(self, e: Array) -> Array:
        if e.shape[-1] != 2:
            raise ValueError(f"OffsetProjection: offsets of shape {e.shape}, not (..., 2)")
        kernel = self.param("kernel", nn.linear.default_kernel_init, (2, self.features))
        return project_offsets(e, kernel.astype(e.dtype))


class EdgeMessages(nn.Module):
    """The edge-conditioned shift of the `aggregation="edge"` filter (not in the paper):
    ``M(Y)_i = Σ_{edges j->i} σ(Y_j W + e_ij V + b)``, with ``e_ij = x_j − x_i`` the
    offset of the sender as the receiver observes it.

    Eq. 14's ``S Y`` sums the neighbours' features, so a receiver cannot tell which
    neighbour sent what, nor compose a neighbour's offsets with its own; here each message
    is a nonlinear function of the sender's features and of where the sender is. The
    matrix product is per node (``Y W``); per edge only an addition and σ.

    The graph is a kNN graph of ``umpjax.sim.world`` (``edge_offsets`` reads the offsets
    from that layout): node i's k in-edges are edges i·k … i·k + k − 1, so the sum over a
    receiver's edges is k − 1 additions of (nodes, features) slices, in edge order: the
    numbers of ``segment_sum`` to the bit. XLA fuses them with the messages into one loop
    that writes only the (nodes, features) sum; a segment sum is a scatter that writes the
    (edges, features) messages out first (1.7 times slower at 10⁶ robots on the CPU), and
    so is a ``jnp.sum`` over the axis of k, which XLA's CPU backend hands to a reduction
    of its own (the action 1.3 times slower at 10⁵).

    Call: ``(y (total_nodes, F), senders, receivers, edge_offsets (total_edges, 2)) ->
    (total_nodes, features)``.
    """

    features: int
    activation: Activation = default_activation

    @nn.compact
    def __call__(self, y: Array, senders: Array, receivers: Array, edge_offsets: Array) -> Array:
        # The offsets tied to this call's input: each call's projection is then its own
        # value, which XLA fuses into its own messages; left as one value shared by the
        # K − 1 shifts of a filter, it is written out once and read K − 1 times.
        edge_offsets, y = jax.lax.optimization_barrier((edge_offsets, y))
        sent = nn.Dense(self.features, name="W")(y)[senders]
        where = OffsetProjection(self.features, name="V")(edge_offsets)
        nodes, k = y.shape[0], senders.shape[0] // y.shape[0]
        messages = self.activation(sent + where).reshape(nodes, k, self.features)
        total = messages[:, 0]
        for edge in range(1, k):
            total = total + messages[:, edge]
        return total


class AttentionMessages(nn.Module):
    """The attention shift of the `aggregation="attention"` filter (not in the paper):
    ``M(Y)_i = Σ_{edges j->i} α_ij ⊙ σ(Y_j W + e_ij V + b)``, the messages of
    ``EdgeMessages`` weighed by a softmax over the receiver's in-edges, one per head:
    ``α_ij = softmax_j(q_i · κ_ij / √d)`` with the query ``q_i = Y_i Q`` and the key
    ``κ_ij = Y_j K + e_ij P`` (``heads`` heads of ``d = features / heads`` channels).

    Where the edge shift adds every neighbour's message, a receiver here chooses whom to
    listen to, per channel group and from what it holds itself, as a transformer over the
    k-nearest neighbourhood does. The weights of a receiver sum to one, so it averages.

    Call: ``(y (total_nodes, F), senders, receivers, edge_offsets (total_edges, 2)) ->
    (total_nodes, features)``.
    """

    features: int
    activation: Activation = default_activation
    heads: int = 4

    @nn.compact
    def __call__(self, y: Array, senders: Array, receivers: Array, edge_offsets: Array) -> Array:
        if self.features % self.heads:
            raise ValueError(
                f"network.features={self.features}: the attention shift needs a multiple "
                f"of its {self.heads} heads"
            )
        nodes, edges = y.shape[0], senders.shape[0]
        width = self.features // self.heads
        values = self.activation(
            nn.Dense(self.features, name="W")(y)[senders]
            + OffsetProjection(self.features, name="V")(edge_offsets)
        )
        queries = nn.Dense(self.features, use_bias=False, name="Q")(y)[receivers]
        keys = nn.Dense(self.features, use_bias=False, name="K")(y)[senders] + OffsetProjection(
            self.features, name="P"
        )(edge_offsets)
        logits = jnp.sum((queries * keys).reshape(edges, self.heads, width), axis=-1)
        weights = jraph.segment_softmax(
            logits / jnp.sqrt(width), receivers, nodes, indices_are_sorted=True
        )
        weighted = values.reshape(edges, self.heads, width) * weights[..., None]
        return jax.ops.segment_sum(
            weighted.reshape(edges, self.features),
            receivers,
            num_segments=nodes,
            indices_are_sorted=True,
        )


# The shifts that read the senders' offsets, by `aggregation`; "sum" is eq. 14's S Y.
MESSAGES = {"edge": EdgeMessages, "attention": AttentionMessages}


def edge_offsets(graph: jraph.GraphsTuple) -> Array:
    """``(total_edges, 2)``: for each edge j -> i of a kNN graph of ``umpjax.sim.world``, the
    sender's offset ``x_j − x_i``, read from the receiver's observation (its k nearest
    robots, nearest first, are its in-edges in the same order; docs/design.md §4)."""
    nodes, edges = graph.nodes.shape[0], graph.senders.shape[0]
    k = edges // nodes
    return graph.nodes[:, 2 + 2 * k : 2 + 4 * k].reshape(edges, 2)


AGGREGATIONS = ("sum", *MESSAGES)


def with_time(graph: jraph.GraphsTuple, horizon: int) -> jraph.GraphsTuple:
    """The graph with every robot's observation augmented by t / T, the normalized step of
    its simulation (the authors' code appends it to every input; not in the paper's
    text). t comes from ``graph.globals`` ``(n_graphs, 1)`` (``world.graphs_tuple``'s
    ``t``); no globals count as t = 0, which is what an init or a shape needs."""
    nodes = graph.nodes
    if graph.globals is None:
        time = jnp.zeros((nodes.shape[0], 1), nodes.dtype)
    else:
        per_graph = graph.globals.astype(nodes.dtype) / horizon
        time = jnp.repeat(per_graph, graph.n_node, axis=0, total_repeat_length=nodes.shape[0])
    return graph._replace(nodes=jnp.concatenate([nodes, time], axis=-1))


# --------------------------------------------------------------------------------------
# MLPs
# --------------------------------------------------------------------------------------
class MLP(nn.Module):
    """Pointwise MLP ``in -> hidden -> ... -> hidden -> out`` with ``num_layers`` Dense.

    ``activate_last``: apply σ after the last Dense as well (eq. 15 does; read-in/out don't).
    ``last_init_scale``: variance multiplier of the last Dense's LeCun init.
    Call: ``(…, F_in) -> (…, out_features)``.
    """

    hidden_features: int
    out_features: int
    num_layers: int = 3
    activation: Activation = default_activation
    activate_last: bool = False
    last_init_scale: float = 1.0

    @nn.compact
    def __call__(self, x: Array) -> Array:
        if self.num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {self.num_layers}")
        for i in range(self.num_layers - 1):
            x = self.activation(nn.Dense(self.hidden_features, name=f"dense_{i}")(x))
        x = nn.Dense(
            self.out_features,
            kernel_init=_scaled_lecun(self.last_init_scale),
            name=f"dense_{self.num_layers - 1}",
        )(x)
        return self.activation(x) if self.activate_last else x


class GNNLayer(nn.Module):
    """One GNN layer: eq. 14 followed by the residual local MLP of eq. 15.

    Call: ``(z (total_nodes, F), senders, receivers, delayed, edge_offsets) ->
    (total_nodes, F)`` (``delayed``, ``edge_offsets``: see ``GraphFilter``, or None).
    """

    features: int
    filter_taps: int = 3
    mlp_layers: int = 3
    mlp_features: int = 256
    activation: Activation = default_activation
    residual_init_scale: float = 1.0
    aggregation: str = "sum"

    @nn.compact
    def __call__(self, z: Array, senders: Array, receivers: Array, delayed, edge_offsets) -> Array:
        # eq. 14: Ẑ = σ(Σ_k S^k Z H_k)
        z_hat = GraphFilter(
            self.features,
            self.filter_taps,
            self.activation,
            aggregation=self.aggregation,
            name="filter",
        )(z, senders, receivers, delayed, edge_offsets)
        # eq. 15: Z ← Z + σ(σ(Ẑ W_1) … W_{L_MLP})
        update = MLP(
            self.mlp_features,
            self.features,
            self.mlp_layers,
            self.activation,
            activate_last=True,
            last_init_scale=self.residual_init_scale,
            name="mlp",
        )(z_hat)
        return z + update

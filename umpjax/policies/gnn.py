"""Graph neural network policy (actor) and per-robot critics (paper §III-A, docs/design.md
§8), built from the layers of `umpjax.policies.graph_filter` (its docstring: the graph
convention); `umpjax.policies.network_params.NetworkParams` builds them from a config.

Architecture
------------
``GNN``: read-in MLP (F_in -> F), ``num_layers`` residual layers, read-out MLP (F -> out).
Each layer is

    Ẑ = σ( Σ_{k=0}^{K-1} S^k Z H_k )                      (eq. 14, ``GraphFilter``)
    Z ← Z + σ( σ( σ(Ẑ W_1) W_2 ) ... W_{L_MLP} )          (eq. 15, ``ResidualMLP``)

with ``H_k ∈ R^{F×F}`` (one bias for the whole filter), ``W_1 ∈ R^{F×G}``,
``W_i ∈ R^{G×G}``, ``W_{L_MLP} ∈ R^{G×F}`` (each ``W`` with a bias).

Choices where the paper is silent
---------------------------------
* σ = ``leaky_relu`` (negative slope 0.2, configurable through ``activation``). A leaky
  slope matters here because eq. 15 applies σ to the *last* MLP layer too, so with a
  plain ReLU every residual update would be non-negative.
* The read-in and read-out MLPs have ``mlp_layers`` layers with ``mlp_features`` hidden
  units (F_in -> G -> ... -> F and F -> G -> ... -> out); their last layer is linear
  (no σ), so the read-out can produce signed velocities / Q-values.
* Init: LeCun-normal for every hidden weight; the last weight of each residual MLP is
  scaled by ``1 / num_layers`` (variance) so that the residual stream does not grow
  with depth at init; the read-out's last layer is scaled by ``0.01`` so that the
  initial policy outputs are small (near-linear region of the actor's squash). The
  filter taps use fan-in ``K·F``. ``S`` is the raw 0/1 adjacency (docs/design.md §4) — no degree
  normalisation; with exactly ``k`` in-edges per node ``S^k Z`` is at most ``k^k``
  times ``Z``, which the shared fan-in init and Adam absorb.
* Actor squash: ``u = v · u_max · tanh(‖v‖) / ‖v‖`` (radial, smooth, direction
  preserving, ``‖u‖ < u_max``); for ``‖v‖ → 0`` it uses the Taylor series
  ``tanh(r)/r ≈ 1 − r²/3 + 2r⁴/15`` with the double-``where`` trick, so values and
  gradients are finite everywhere (including ``v = 0``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import flax.linen as nn
import jax.numpy as jnp
import jraph
import optax
from flax.training.train_state import TrainState

from umpjax.policies.graph_filter import (
    MESSAGES,
    MLP,
    Activation,
    Array,
    GNNLayer,
    default_activation,
    edge_offsets,
    with_time,
)
from umpjax.policies.shield import Shield


# --------------------------------------------------------------------------------------
# GNN
# --------------------------------------------------------------------------------------
class Network(nn.Module):
    """The sizes and options every GNN of this module shares, with the paper's defaults
    (§IV-A): L=5 layers, K=3 filter taps, F=128, L_MLP=3, G=256; the typed config block
    (`umpjax.policies.network_params.NetworkParams`) takes its defaults from here."""

    features: int = 128
    filter_taps: int = 3
    num_layers: int = 5
    mlp_layers: int = 3
    mlp_features: int = 256
    activation: Activation = default_activation
    aggregation: str = "sum"

    def sizes(self) -> dict[str, Any]:
        """The fields above, as keyword arguments of another `Network`."""
        own = dataclasses.fields(Network)
        return {f.name: getattr(self, f.name) for f in own if f.name not in ("parent", "name")}


class GNN(Network):
    """Φ(O, S): read-in MLP -> ``num_layers`` × (eq. 14 + eq. 15) -> read-out MLP.

    Receptive field: ``L·(K−1)`` hops in the receive direction (read-in/out are
    pointwise).

    Call: ``(graph: GraphsTuple with nodes (total_nodes, F_in), delayed=None) ->
    (total_nodes, out_features)``; ``delayed``: ``(last, fresh)``, ``last``
    ``(L, K, total_nodes, F)`` each layer's taps of the last step (``GraphFilter``).

    With ``memory`` = H > 0 (not in the paper) each robot keeps a state h of H floats: the
    last layer's features z become z + h W_r before the read-out, and h' = GRU(h, z) is
    the next step's. W_r starts at zero, so a memory network starts as the memoryless one
    and h = 0 (``hidden=None``) is it exactly. Called with ``hidden`` (total_nodes, H), it
    returns ``(out, h')``.
    """

    out_features: int = 2
    readout_init_scale: float = 1e-2
    memory: int = 0

    @nn.compact
    def __call__(
        self,
        graph: jraph.GraphsTuple,
        delayed: tuple[Array, Array] | None = None,
        hidden: Array | None = None,
    ):
        senders, receivers = graph.senders, graph.receivers
        offsets = edge_offsets(graph) if self.aggregation in MESSAGES else None
        z = MLP(self.mlp_features, self.features, self.mlp_layers, self.activation, name="readin")(
            graph.nodes
        )
        for layer in range(self.num_layers):
            z = GNNLayer(
                self.features,
                self.filter_taps,
                self.mlp_layers,
                self.mlp_features,
                self.activation,
                residual_init_scale=1.0 / max(self.num_layers, 1),
                aggregation=self.aggregation,
                name=f"layer_{layer}",
            )(
                z,
                senders,
                receivers,
                None if delayed is None else (delayed[0][layer], delayed[1]),
                offsets,
            )
        if self.memory:
            h = jnp.zeros((z.shape[0], self.memory), z.dtype) if hidden is None else hidden
            new_hidden, _ = nn.GRUCell(self.memory, name="memory")(h, z)
            z = z + nn.Dense(
                self.features, use_bias=False, kernel_init=nn.initializers.zeros, name="recall"
            )(h)
        out = MLP(
            self.mlp_features,
            self.out_features,
            self.mlp_layers,
            self.activation,
            last_init_scale=self.readout_init_scale,
            name="readout",
        )(z)
        return out if hidden is None or not self.memory else (out, new_hidden)


# --------------------------------------------------------------------------------------
# actor / critics
# --------------------------------------------------------------------------------------
def radial_squash(v: Array, max_speed: float) -> Array:
    """``u = v · max_speed · tanh(‖v‖)/‖v‖`` row-wise; ``(…, d) -> (…, d)``, ``‖u‖ < max_speed``.

    Smooth with finite gradients everywhere: below ``‖v‖ = 1e-3`` the ratio uses its Taylor
    series, and the norm is computed on a safe input (double-``where``) so no NaN leaks
    into the gradient at ``v = 0``.
    """
    r2 = jnp.sum(v * v, axis=-1, keepdims=True)
    small = r2 < 1e-6
    r = jnp.sqrt(jnp.where(small, 1.0, r2))
    ratio = jnp.where(small, 1.0 - r2 / 3.0 + 2.0 * r2 * r2 / 15.0, jnp.tanh(r) / r)
    return v * (max_speed * ratio)


class Actor(Network):
    """Decentralized policy U = Φ(O, S): a ``GNN`` (out 2) followed by ``radial_squash``.

    Call: ``(graph, delayed=None, hidden=None) -> (total_nodes, 2)`` velocities with norm
    < ``max_speed``, or ``(velocities, h')`` with ``hidden`` and ``memory`` > 0
    (``delayed``, ``memory``: see ``GNN``).
    """

    max_speed: float = 0.5
    time_feature: bool = False  # observe t / T (``with_time``), T = ``horizon``
    horizon: int = 200
    memory: int = 0  # floats of each robot's recurrent state (0: the paper's memoryless)
    # The filter its policies act through (`policies.actor_policy`, APG's rollout); the
    # module's own output is unfiltered, what IL fits to the expert.
    shield: Shield | None = None

    @nn.compact
    def __call__(
        self,
        graph: jraph.GraphsTuple,
        delayed: tuple[Array, Array] | None = None,
        hidden: Array | None = None,
    ):
        if self.time_feature:
            graph = with_time(graph, self.horizon)
        out = GNN(**self.sizes(), out_features=2, memory=self.memory, name="gnn")(
            graph, delayed, hidden
        )
        if isinstance(out, tuple):
            return radial_squash(out[0], self.max_speed), out[1]
        return radial_squash(out, self.max_speed)


class Critic(Network):
    """Per-robot Q = Ψ(O, U, S): the same GNN on ``concat[obs, action]``, out 1.

    Call: ``(graph, actions (total_nodes, 2)) -> (total_nodes,)``.
    """

    readout_init_scale: float = 1.0  # Q-values are not small; default LeCun read-out
    time_feature: bool = False
    horizon: int = 200

    @nn.compact
    def __call__(self, graph: jraph.GraphsTuple, actions: Array) -> Array:
        if self.time_feature:
            graph = with_time(graph, self.horizon)
        x = jnp.concatenate([graph.nodes, actions.astype(graph.nodes.dtype)], axis=-1)
        q = GNN(
            **self.sizes(),
            out_features=1,
            readout_init_scale=self.readout_init_scale,
            name="gnn",
        )(graph._replace(nodes=x))
        return q[..., 0]


class TwinCritic(Network):
    """Two independent ``Critic``s (TD3), vmapped over a leading parameter axis of size 2.

    Params have a leading axis 2 (``params['critics'][...]`` leaves are ``(2, …)``), each
    slice initialised with its own RNG. Call: ``(graph, actions (total_nodes, 2)) ->
    (2, total_nodes)``.
    """

    readout_init_scale: float = 1.0
    num_critics: int = 2
    time_feature: bool = False
    horizon: int = 200

    @nn.compact
    def __call__(self, graph: jraph.GraphsTuple, actions: Array) -> Array:
        vmapped = nn.vmap(
            Critic,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=self.num_critics,
        )
        return vmapped(
            **self.sizes(),
            readout_init_scale=self.readout_init_scale,
            time_feature=self.time_feature,
            horizon=self.horizon,
            name="critics",
        )(graph, actions)


def train_state(module: nn.Module, params: Any, tx: optax.GradientTransformation) -> TrainState:
    """A flax ``TrainState`` of ``module``'s ``params`` under the optimizer ``tx``.

    Its ``step`` is an int32 array rather than ``TrainState.create``'s Python 0, whose call
    signature differs from the array a chunk returns: a second compile of the chunk.
    """
    return TrainState(
        step=jnp.array(0, jnp.int32),
        apply_fn=module.apply,
        params=params,
        tx=tx,
        opt_state=tx.init(params),
    )

"""The `network` config block: the sizes and options of the actor and the critics, each
field with its default (the paper's, §IV-A, `gnn.Network`'s), its check and its help; and
the networks a block builds (`actor`, `critic`, `twin_critic`)."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from umpjax.policies import gnn
from umpjax.policies.graph_filter import AGGREGATIONS, AttentionMessages
from umpjax.policies.shield import Shield
from umpjax.runtime.config import (
    BOOL,
    COUNT,
    NONNEGATIVE,
    NONNEGATIVE_INTEGER,
    Block,
    choice,
    field,
    require,
)


@dataclasses.dataclass(frozen=True)
class NetworkParams(Block):
    """The network of the actor and the critics."""

    name: ClassVar[str] = "network"
    features: int = field(gnn.Network.features, COUNT, "hidden features F per node")
    filter_taps: int = field(
        gnn.Network.filter_taps, COUNT, "filter taps K: hops a layer's messages reach"
    )
    num_layers: int = field(gnn.Network.num_layers, COUNT, "graph filter layers L")
    mlp_layers: int = field(gnn.Network.mlp_layers, COUNT, "layers L_MLP of each local MLP")
    mlp_features: int = field(
        gnn.Network.mlp_features, COUNT, "hidden features G of the local MLPs"
    )
    aggregation: str = field(
        gnn.Network.aggregation,
        choice(AGGREGATIONS),
        "how a filter tap gathers the neighbours' features: sum, eq. 14's S Z; edge, each "
        "message a function of the sender's features and offset; attention, those messages "
        "weighed by a softmax over the in-edges (neither in the paper)",
    )
    time_feature: bool = field(
        False, BOOL, "every robot also observes t / T (the authors' code; not the paper's text)"
    )
    memory: int = field(
        0,
        NONNEGATIVE_INTEGER,
        "floats of each robot's recurrent state, a GRU read back through weights that start "
        "at zero (0: the paper's memoryless GNN); IL and TD3 keep it at zero, APG trains it",
    )
    shield_margin: float = field(
        0.0,
        NONNEGATIVE,
        "the learned policy acts through the safety shield (umpjax/policies/shield.py): "
        "no robot closes on an observed robot beyond 2R + this margin (m); 0: no shield",
    )

    def _check_fields(self):
        heads = AttentionMessages.heads
        require(
            self.aggregation != "attention" or self.features % heads == 0,
            f"network.features={self.features!r}: network.aggregation='attention' needs "
            f"a multiple of its {heads} heads",
        )

    def _sizes(self, horizon: int) -> dict:
        """The keyword arguments every network of this block shares (T = `horizon`)."""
        return dict(
            features=self.features,
            filter_taps=self.filter_taps,
            num_layers=self.num_layers,
            mlp_layers=self.mlp_layers,
            mlp_features=self.mlp_features,
            aggregation=self.aggregation,
            time_feature=self.time_feature,
            horizon=int(horizon),
        )

    def shield(self, world) -> Shield | None:
        """The shield of this block for robots of `world` (a `WorldParams`: R and Δt), or
        None when `shield_margin` is 0."""
        if not self.shield_margin:
            return None
        return Shield(distance=2 * world.radius + self.shield_margin, dt=world.dt)

    def actor(
        self, max_speed: float = 0.5, horizon: int = 200, shield: Shield | None = None
    ) -> gnn.Actor:
        """The `gnn.Actor` of this block, its speeds below `max_speed`, acting through
        `shield` (`NetworkParams.shield`)."""
        return gnn.Actor(
            max_speed=float(max_speed), memory=self.memory, shield=shield, **self._sizes(horizon)
        )

    def critic(self, horizon: int = 200) -> gnn.Critic:
        """One `gnn.Critic` of this block."""
        return gnn.Critic(**self._sizes(horizon))

    def twin_critic(self, horizon: int = 200) -> gnn.TwinCritic:
        """The `gnn.TwinCritic` (TD3's two independent critics) of this block."""
        return gnn.TwinCritic(**self._sizes(horizon))

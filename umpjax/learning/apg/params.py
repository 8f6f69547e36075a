"""The `apg` config block: the settings of fine-tuning by analytic policy gradients (not in
the paper), each field with its default, its check and its help."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from umpjax.learning.stages import StageParams
from umpjax.runtime.config import (
    COUNT,
    FRACTION,
    NONNEGATIVE,
    NONNEGATIVE_INTEGER,
    POSITIVE,
    RATE,
    Check,
    choice,
    field,
    parse_list,
    require,
)
from umpjax.sim.world import WorldParams


def densities(name: str, value) -> tuple[float, ...]:
    """The densities of a comma-separated string ('0.5,1,2'); '' gives ()."""
    return parse_list(name, value, float, "positive", empty=True)


def team_sizes(name: str, value) -> tuple[int, ...]:
    """The team sizes of a comma-separated string ('20,50,100'); '' gives ()."""
    return parse_list(name, value, int, "positive", empty=True)


@dataclasses.dataclass(frozen=True)
class APGParams(StageParams):
    """Fine-tuning by analytic policy gradients through the world
    (umpjax/learning/apg/learner.py): Adam on the discounted smooth coverage + collision
    cost, truncated every `window` steps, the exported policy the mean of the last
    `average_epochs` iterates."""

    name: ClassVar[str] = "apg"
    epochs: int = field(100, COUNT, "epochs of analytic policy gradients")
    trajectories: int = field(16, COUNT, "rollouts per epoch")
    window: int = field(25, COUNT, "steps per truncated window; divides the horizon")
    learning_rate: float = field(1e-4, RATE, "Adam learning rate at the start")
    learning_rate_final: float = field(
        1e-4, RATE, "cosine decay to it when it differs from learning_rate"
    )
    max_grad_norm: float = field(1.0, POSITIVE, "gradients clipped to this global norm")
    average_epochs: int = field(
        1, COUNT, "the exported policy averages the last this many epochs' iterates"
    )
    collision_weight: float = field(
        1.0, NONNEGATIVE, "weight of the hinge penalty on close robot pairs"
    )
    safe_distance: float = field(0.15, POSITIVE, "pairs closer than this (m) are penalized; > 2R")
    temperature: float = field(0.25, POSITIVE, "temperature (m) of the softmin goal distance")
    coverage_cost: str = field(
        "softmin",
        choice(("softmin", "assigned")),
        "softmin: each goal's softmin distance to the robots; assigned: each robot's distance "
        "to its goal in the LSAP of the state (eq. 17's d_i)",
    )
    collision_gamma: float = field(
        0.99,
        FRACTION,
        "per-step discount of the collision term: 0.99 like the coverage (eq. 10); 1 weighs "
        "every step alike, as Table I counts collisions",
    )
    coverage_gamma: float = field(
        0.0,
        FRACTION,
        "per-step discount of the coverage term (0: the world's γ, as eq. 10; 1: every step "
        "alike, so robots still idle late are pulled as hard)",
    )
    n_agents: int = field(
        0,
        NONNEGATIVE_INTEGER,
        "team size of the APG rollouts and of its held-out evaluation (0: the world's; the "
        "GNN is size-free)",
    )
    densities: str = field(
        "",
        Check("'' or distinct positive numbers, comma-separated (e.g. 0.5,1,2)", densities),
        "densities of the APG rollouts, trajectory b at the b-th cyclically, in one program "
        "('': the world's; the held-out evaluation stays at the world's)",
    )
    team_sizes: str = field(
        "",
        Check("'' or distinct positive integers, comma-separated (e.g. 20,50,100)", team_sizes),
        "team sizes of the APG rollouts, each in turn every epoch, one Adam step per window "
        "('': apg.n_agents, or the world's; the held-out evaluation stays there)",
    )

    def _check_fields(self):
        require(
            self.average_epochs <= self.epochs,
            f"apg.average_epochs={self.average_epochs!r}: must be between 1 (export the "
            f"last epoch's parameters) and apg.epochs={self.epochs}",
        )

    def stage_world(self, world: WorldParams) -> WorldParams:
        """The world of the APG rollouts and of its held-out evaluation: `world` at
        `n_agents` robots when it is set."""
        return world.replace(n_agents=self.n_agents) if self.n_agents else world

    def check_world(self, world):
        require(
            world.horizon % self.window == 0,
            f"apg.window={self.window!r}: must be a positive divisor of the horizon "
            f"T={world.horizon}",
        )
        for n_agents in self.sizes(world):  # each world must be sampleable: WorldParams' error
            sized = world.replace(n_agents=n_agents)
            for density in self.rollout_densities():
                sized.replace(density=density)

    def rollout_densities(self) -> tuple[float, ...]:
        """The densities of the training rollouts, cyclically; () at the world's."""
        return densities("apg.densities", self.densities)

    def sizes(self, world) -> tuple[int, ...]:
        """The team sizes of the training rollouts, in the order an epoch runs them."""
        return team_sizes("apg.team_sizes", self.team_sizes) or (self.stage_world(world).n_agents,)

    def split_batches(self):
        return {"apg.trajectories": self.trajectories}

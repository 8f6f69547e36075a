"""The `td3` config block: TD3 fine-tuning's settings, each field with its default (the
paper's), its check and its help."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from umpjax.learning.stages import StageParams
from umpjax.runtime.config import (
    COUNT,
    NONNEGATIVE,
    NONNEGATIVE_INTEGER,
    POSITIVE,
    RATE,
    field,
    number,
    require,
)

_UNIT = number(0.0, 1.0, low_open=True)  # (0, 1]


@dataclasses.dataclass(frozen=True)
class TD3Params(StageParams):
    """TD3 fine-tuning (§IV-B): actor frozen for 100 epochs (critic lr 1e-4), then 50
    epochs of linear ramp to actor 1e-5 / critic 5e-5, constant to epoch 500; α=30, β=0.1
    (eq. 17); τ=0.005, policy delay 2, γ=0.99; the rest as in IL. Noise scales
    (unspecified in the paper) are TD3's defaults relative to u_max = 0.5 m/s:
    exploration σ = 0.1·a_max, target smoothing σ = 0.2·a_max clipped at 0.5·a_max."""

    name: ClassVar[str] = "td3"
    epochs: int = field(500, COUNT, "epochs of TD3")
    actor_frozen_epochs: int = field(100, NONNEGATIVE_INTEGER, "epochs that train the critic only")
    ramp_epochs: int = field(50, COUNT, "epochs of the linear ramp to the final learning rates")
    critic_lr: float = field(1e-4, RATE, "critic learning rate while the actor is frozen")
    critic_lr_final: float = field(5e-5, RATE, "critic learning rate after the ramp")
    actor_lr_final: float = field(1e-5, RATE, "actor learning rate after the ramp")
    trajectories: int = field(100, COUNT, "noisy trajectories collected per epoch")
    buffer_size: int = field(100_000, COUNT, "transitions the replay buffer holds")
    batch_size: int = field(512, COUNT, "transitions per update")
    updates_per_epoch: int = field(40, COUNT, "TD3 updates per epoch")
    weight_decay: float = field(1e-8, NONNEGATIVE, "AdamW weight decay")
    alpha: float = field(30.0, NONNEGATIVE, "α of the reward (eq. 17): weight of the collisions")
    beta: float = field(0.1, POSITIVE, "β of the reward (eq. 17)")
    gamma: float = field(0.99, _UNIT, "discount of the critic's return")
    tau: float = field(0.005, _UNIT, "target networks' Polyak rate")
    policy_delay: int = field(2, COUNT, "critic updates per actor update")
    explore_noise: float = field(0.05, NONNEGATIVE, "σ (m/s) of the exploration noise")
    target_noise: float = field(0.1, NONNEGATIVE, "σ (m/s) of the target policy smoothing")
    target_noise_clip: float = field(0.25, NONNEGATIVE, "clip (m/s) of the target smoothing noise")
    n_step: int = field(
        1,
        COUNT,
        "rewards the critics' target sums before it bootstraps (1: the paper's one-step TD "
        "target; n: Σ_{k<n} γ^k r_{t+k} + γ^n min Q'(s_{t+n}, ·))",
    )
    monte_carlo_epochs: int = field(
        0,
        NONNEGATIVE_INTEGER,
        "first epochs whose critics regress on each transition's Monte-Carlo return instead "
        "of the TD target (0: the paper's TD target throughout)",
    )
    bc_weight: float = field(
        0.0,
        NONNEGATIVE,
        "0: the paper's plain TD3 actor objective; > 0: TD3+BC, the actor anchored to the "
        "expert (umpjax/learning/td3/learner.py)",
    )

    def _check_fields(self):
        self._check_batch_fits()
        require(
            self.policy_delay <= self.updates_per_epoch,
            f"td3.policy_delay={self.policy_delay!r}: must be <= "
            f"td3.updates_per_epoch={self.updates_per_epoch} (the actor updates every "
            f"policy_delay critic updates, at least once an epoch)",
        )

    def split_batches(self):
        return {"td3.trajectories": self.trajectories, "td3.batch_size": self.batch_size}

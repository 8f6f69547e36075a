"""The `il` config block: imitation learning's settings, each field with its default (the
paper's), its check and its help."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from umpjax.learning.stages import StageParams
from umpjax.runtime.config import (
    COUNT,
    FRACTION,
    NONNEGATIVE,
    NONNEGATIVE_INTEGER,
    RATE,
    field,
    require,
)


@dataclasses.dataclass(frozen=True)
class ILParams(StageParams):
    """Imitation learning (§III-B, §IV-A): AdamW lr 5e-4, weight decay 1e-8, batch 512
    states, 161 epochs of 100 trajectories, a buffer of 100,000 states;
    β(epoch) = 0.5·0.99^epoch (authors' code)."""

    name: ClassVar[str] = "il"
    epochs: int = field(161, COUNT, "epochs of imitation learning")
    trajectories: int = field(100, COUNT, "trajectories collected per epoch")
    buffer_size: int = field(100_000, COUNT, "states the replay buffer holds")
    batch_size: int = field(512, COUNT, "states per update")
    updates_per_epoch: int = field(40, COUNT, "AdamW updates per epoch")
    learning_rate: float = field(5e-4, RATE, "learning rate at the start")
    learning_rate_final: float = field(
        5e-4, RATE, "cosine decay to it over all updates when it differs from learning_rate"
    )
    weight_decay: float = field(1e-8, NONNEGATIVE, "AdamW weight decay")
    expert_prob: float = field(
        0.5, FRACTION, "β at epoch 0: the probability that the expert drives (DAgger)"
    )
    expert_decay: float = field(0.99, FRACTION, "β decays by this factor per epoch")
    action_noise: float = field(
        0.0, NONNEGATIVE, "σ (m/s) of the noise on the driver's applied action (DART; paper: 0)"
    )
    velocity_dropout: float = field(
        0.0, FRACTION, "fraction of sampled states whose observed velocity is zeroed (paper: 0)"
    )
    average_epochs: int = field(
        1,
        COUNT,
        "the exported policy averages the parameters after each of the last this many epochs "
        "(stochastic weight averaging; paper: 1, the last epoch's)",
    )
    rollout_group: int = field(
        0,
        NONNEGATIVE_INTEGER,
        "trajectories rolled out per batch, batches one after the other (0: all at once)",
    )

    def _check_fields(self):
        self._check_batch_fits()
        require(
            self.average_epochs <= self.epochs,
            f"il.average_epochs={self.average_epochs!r}: must be between 1 (export the "
            f"last epoch's parameters) and il.epochs={self.epochs}",
        )
        require(
            not self.rollout_group or self.trajectories % self.rollout_group == 0,
            f"il.rollout_group={self.rollout_group!r}: must be 0 (all trajectories in "
            f"one batch) or divide il.trajectories={self.trajectories}",
        )

    def split_batches(self):
        group = "il.rollout_group" if self.rollout_group else "il.trajectories"
        return {group: self.rollout_group or self.trajectories, "il.batch_size": self.batch_size}

    @classmethod
    def _migrate(cls, values):
        # Before learning_rate_final existed the rate was constant.
        if "learning_rate" in values:
            values.setdefault("learning_rate_final", values["learning_rate"])
        return values

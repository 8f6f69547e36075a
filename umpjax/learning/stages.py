"""The training stages behind one interface, and the registry that names them.

A stage is one folder, `umpjax/learning/<stage>/`: its config block's params (`params.py`,
a `StageParams`), its learner (`learner.py`) and, in its `__init__.py`, the one line that
registers its `StageSpec` (its name, params, learner's factory, the stage it starts from,
its policy's label) with `register`. Everything else derives from `REGISTRY`: the config
blocks that `hparams.TrainingParams` validates, the checkpoint stages and their PRNG keys,
the learned policy `gnn_<name>` that evaluation loads, `--help`. The built-in stages
(`imitation`, `td3`, `apg`) register when `umpjax.learning` is imported.

A factory returns a `Learner`, the one shape of every stage: its `actor`, its
`init(key, actor_params=None)`, its jitted `train_chunk(state, epochs)` (`chunk` builds it
from the stage's one-epoch step) and its last epoch; its state has `.epoch` and
`.policy_params`. Learner
states hold their networks as flax `TrainState`s; a learner checkpoint written before they
did (IL, TD3 or APG) does not fit them and is refused in one line (train again in a new
workdir). Exported policies, params only (`pretrained/`), are not affected.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from umpjax.policies import gnn, policy_names
from umpjax.runtime import devices
from umpjax.runtime.config import Block, require
from umpjax.sim.world import WorldParams, observe, reset


class StageParams(Block):
    """A stage's config block: a `Block` with an `epochs` field, checked against the world
    it trains in, whose batches split over the devices."""

    def split_batches(self) -> dict[str, int]:
        """Qualified field -> size of each batch the stage splits over the devices
        (docs/design.md §19)."""
        return {}

    def check_world(self, world: WorldParams) -> None:
        """Checks against the world the stage trains in; ValueError in one line."""

    def _check_batch_fits(self) -> None:
        """A stage with a replay buffer: its batch is drawn from it, so it fits in it."""
        require(
            self.batch_size <= self.buffer_size,
            f"{self.name}.buffer_size={self.buffer_size!r}: must be >= "
            f"{self.name}.batch_size={self.batch_size} (a batch is drawn from the buffer)",
        )


class StageSpec(NamedTuple):
    name: str  # its config block's key, its checkpoints/<name>, its policy gnn_<name>
    params: type  # its config block's typed params (a `StageParams`)
    # The validated training config (`hparams.TrainingParams`: the stage's block is its
    # `blocks[name]`) -> the stage's `Learner`.
    make: Callable[[Any], Any]
    # The stage whose exported policy it fine-tunes (None: it starts from scratch).
    starts_from: str | None
    label: str  # the paper's label of its policy ('GNN (IL)')
    # Folded into the stage's PRNG key (`training.stage_key`) and its place in the
    # pipeline order: the built-in stages 0, 1, 2; None: 2^16 + the CRC-32 of the name
    # mod 2^16, after them. Fixed by the spec, never by the order of registration.
    key_index: int | None = None

    @property
    def key(self) -> int:
        if self.key_index is not None:
            return self.key_index
        return 2**16 + zlib.crc32(self.name.encode()) % 2**16


# Stage name -> its spec, in pipeline order (by `StageSpec.key`, whatever the order in
# which the stage modules were imported).
REGISTRY: dict[str, StageSpec] = {}


def register(spec: StageSpec) -> StageSpec:
    """Adds `spec` to `REGISTRY` and its learned policy `gnn_<name>` to `policy_names`."""
    if spec.name in REGISTRY:
        raise ValueError(f"stage {spec.name!r}: registered already")
    taken = {other.key: name for name, other in REGISTRY.items()}
    if not 0 <= spec.key < 2**32 or spec.key in taken:
        raise ValueError(
            f"stage {spec.name!r}: key_index={spec.key} is "
            + (f"stage {taken[spec.key]!r}'s" if spec.key in taken else "not in [0, 2^32)")
        )
    earlier = REGISTRY.get(spec.starts_from)
    if spec.starts_from == spec.name or (earlier is not None and earlier.key > spec.key):
        raise ValueError(
            f"stage {spec.name!r}: starts from {spec.starts_from!r}, which must come before "
            f"it in the pipeline (a smaller key_index)"
        )
    policy_names.register_learned(spec.name, spec.label)
    REGISTRY[spec.name] = spec
    ordered = sorted(REGISTRY.values(), key=lambda s: s.key)
    REGISTRY.clear()
    REGISTRY.update((s.name, s) for s in ordered)
    labels = dict(policy_names.STAGE_LABELS)  # the same order, for the layers below
    policy_names.STAGE_LABELS.clear()
    policy_names.STAGE_LABELS.update((name, labels[name]) for name in REGISTRY)
    return spec


class Learner(NamedTuple):
    """A stage's learner, what its factory returns."""

    actor: gnn.Actor  # the network of the policy the stage exports
    # (key, actor_params=None) -> learner state with `.epoch` and `.policy_params`; a
    # fine-tuning stage starts from `actor_params`, IL from fresh ones when None.
    init: Callable[..., Any]
    # (state, epochs static) -> (state, metrics name -> (epochs,)); donates `state`.
    train_chunk: Callable[..., Any]
    epochs: int  # the stage's last epoch
    # (state, key) -> (state, losses): one update of the parameters on a batch drawn from
    # the state's buffer, as the epochs run it (the benchmarks time it and count its
    # flops); None for a stage whose epoch has no such update (APG).
    update: Callable[..., Any] | None = None


def chunk(epoch: Callable[[Any, None], tuple[Any, dict]]) -> Callable[..., Any]:
    """A learner's `train_chunk` from its one-epoch step `epoch(state, None) -> (state,
    metrics)`: `epochs` of them scanned into one jitted call that donates its input state,
    the state and the metrics whole on every device (and process), so each can read them."""

    def train_chunk(state, epochs: int):
        return devices.replicate(jax.lax.scan(epoch, state, None, length=epochs))

    return jax.jit(train_chunk, static_argnums=1, donate_argnums=0)


def make_stage(params, name: str) -> Learner:
    """The learner of stage `name` of the validated training config `params`
    (`hparams.TrainingParams`, which checked the stage's block against its world)."""
    return REGISTRY[name].make(params)


def abstract_actor_params(actor: gnn.Actor, world: WorldParams):
    """Shapes and dtypes of `actor`'s parameters, computing nothing: what a policy restores
    into. They do not depend on the team size."""

    def init(key):
        state = reset(key, world)
        return actor.init(key, observe(state.positions, state.goals, state.velocity, world))

    return jax.eval_shape(init, jax.random.PRNGKey(0))


def abstract_state(learner: Learner, world: WorldParams):
    """Shapes and dtypes of `learner`'s state, from its own `init`: what a checkpoint of its
    stage restores into."""
    return jax.eval_shape(
        learner.init, jax.random.PRNGKey(0), abstract_actor_params(learner.actor, world)
    )

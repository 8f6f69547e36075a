"""The training stages behind one interface, and the registry that names them.

A stage is one module that defines its learner and registers one `StageSpec` (its name, its
config block's typed params, its learner's factory, the stage it starts from, its policy's
label) with `register`; everything else derives from `REGISTRY`: the config blocks that
`hparams.TrainingParams` validates, the checkpoint stages and their PRNG keys, the learned
policy `gnn_<name>` that evaluation loads, `--help`. The built-in stages (`imitation`,
`td3`, `apg`) register when `umpjax.learning` is imported.

A learner (what the factory returns) has an `actor`, an `init(key, actor_params=None)` and a
jitted `train_chunk(state, epochs)`; its state has `.epoch` and `.policy_params`. Learner
states hold their networks as flax `TrainState`s; a learner checkpoint written before they
did (IL, RL or APG) does not fit them and is refused in one line (train again in a new
workdir). Exported policies, params only (`pretrained/`), are not affected.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from umpjax.policies import gnn, policy_names
from umpjax.sim.world import WorldParams, observe, reset


class StageSpec(NamedTuple):
    name: str  # its config block's key, its checkpoints/<name>, its policy gnn_<name>
    params: type  # its config block's typed params (an `hparams.Block`, with `epochs`)
    make: Callable[[Any, WorldParams], Any]  # (training config, world) -> its learner
    # The stage whose exported policy it fine-tunes (None: it starts from scratch).
    starts_from: str | None
    label: str  # the paper's label of its policy ('GNN (IL)')


# Stage name -> its spec, in pipeline order: the order the stages registered in. A stage's
# index here is folded into its PRNG key (`training.stage_key`), so a new stage registers
# after the built-in ones (`umpjax/learning/__init__.py` fixes their order).
REGISTRY: dict[str, StageSpec] = {}


def register(spec: StageSpec) -> StageSpec:
    """Adds `spec` to `REGISTRY` and its learned policy `gnn_<name>` to `policy_names`."""
    if spec.name in REGISTRY:
        raise ValueError(f"stage {spec.name!r}: registered already")
    if spec.starts_from is not None and spec.starts_from not in REGISTRY:
        raise ValueError(
            f"stage {spec.name!r}: starts from {spec.starts_from!r}, which is not registered "
            f"before it"
        )
    policy_names.register_learned(spec.name, spec.label)
    REGISTRY[spec.name] = spec
    return spec


class Stage(NamedTuple):
    name: str  # its key in `REGISTRY` and in the config
    actor: gnn.Actor  # the network of the policy the stage exports
    # (key, actor_params=None) -> learner state with `.epoch` and `.policy_params`; a
    # fine-tuning stage starts from `actor_params`, IL from fresh ones when None.
    init: Callable[..., Any]
    # (state, epochs static) -> (state, metrics name -> (epochs,)); donates `state`.
    train_chunk: Callable[..., Any]
    epochs: int  # the stage's last epoch


def make_stage(config, name: str, world: WorldParams) -> Stage:
    """The stage `name` of the training config `config` (its block validated: ValueError in
    one line)."""
    spec = REGISTRY[name]
    learner = spec.make(config, world)
    epochs = spec.params.from_config(config[name]).epochs
    return Stage(name, learner.actor, learner.init, learner.train_chunk, epochs)


def abstract_actor_params(actor: gnn.Actor, world: WorldParams):
    """Shapes and dtypes of `actor`'s parameters, computing nothing: what a policy restores
    into. They do not depend on the team size."""

    def init(key):
        state = reset(key, world)
        return actor.init(key, observe(state.positions, state.goals, state.velocity, world))

    return jax.eval_shape(init, jax.random.PRNGKey(0))


def abstract_state(stage: Stage, world: WorldParams):
    """Shapes and dtypes of `stage`'s learner state, from its own `init`: what a checkpoint
    of the stage restores into."""
    return jax.eval_shape(
        stage.init, jax.random.PRNGKey(0), abstract_actor_params(stage.actor, world)
    )

"""The training stages behind one interface, and the registry that names them.

A `Stage` is all that `training.run_stage` needs to train, checkpoint and resume a learner,
and all that `umpjax.storage.trained` needs to restore one. Adding a stage is one module with a
`make_<stage>(config, world)` factory (its learner has an `actor`, an
`init(key, actor_params=None)` and a jitted `train_chunk(state, epochs)`; its state has
`.epoch` and `.policy_params`), its config block in `hparams.STAGE_PARAMS`, and one line in
`FACTORIES`.

Learner states hold their networks as flax `TrainState`s; a learner checkpoint written
before they did (IL, RL or APG) does not fit them and is refused in one line (train again
in a new workdir). Exported policies, params only (`pretrained/`), are not affected.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from umpjax.learning import hparams
from umpjax.learning.apg import make_apg
from umpjax.learning.imitation import make_imitation
from umpjax.learning.td3 import make_td3
from umpjax.policies import gnn
from umpjax.sim.world import WorldParams, observe, reset


class Stage(NamedTuple):
    name: str  # its key in `FACTORIES`, in `hparams.STAGE_PARAMS` and in the config
    actor: gnn.Actor  # the network of the policy the stage exports
    # (key, actor_params=None) -> learner state with `.epoch` and `.policy_params`; a
    # fine-tuning stage starts from `actor_params`, IL from fresh ones when None.
    init: Callable[..., Any]
    # (state, epochs static) -> (state, metrics name -> (epochs,)); donates `state`.
    train_chunk: Callable[..., Any]
    epochs: int  # the stage's last epoch


# Stage name -> factory of its learner, in pipeline order (that of `hparams.STAGE_PARAMS`).
FACTORIES: dict[str, Callable[[Any, WorldParams], Any]] = {
    "il": make_imitation,
    "rl": make_td3,
    "apg": make_apg,
}


def make_stage(config, name: str, world: WorldParams) -> Stage:
    """The stage `name` of the training config `config` (its block validated: ValueError in
    one line)."""
    learner = FACTORIES[name](config, world)
    epochs = hparams.STAGE_PARAMS[name].from_config(config[name]).epochs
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

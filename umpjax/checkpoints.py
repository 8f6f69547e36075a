"""Checkpoints with orbax: atomic saves of a training stage, resume, and restore as a policy.

Layout of a workdir: `config.json` (the training config, written once), and one orbax
`CheckpointManager` directory per stage, `checkpoints/il/<epoch>` and
`checkpoints/rl/<epoch>`, each step holding the stage's whole learner state (so a killed
run resumes exactly) and a JSON record of the epoch.
"""

from __future__ import annotations

import json
import os
from typing import Any

import jax
import ml_collections
import orbax.checkpoint as ocp

STAGES = ("il", "rl", "apg")


def stage_dir(workdir: str, stage: str) -> str:
    return os.path.join(os.path.abspath(workdir), "checkpoints", stage)


def manager(workdir: str, stage: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    """orbax saves into a temporary directory and renames it on commit: never half-written."""
    return ocp.CheckpointManager(
        stage_dir(workdir, stage),
        options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True))


def save(mngr: ocp.CheckpointManager, epoch: int, state: Any, record: dict) -> None:
    mngr.save(epoch, args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                             record=ocp.args.JsonSave(record)))
    mngr.wait_until_finished()


def restore(mngr: ocp.CheckpointManager, like: Any, epoch: int | None = None):
    """(state, record) at `epoch` (default the latest), shaped like the pytree `like`."""
    epoch = mngr.latest_step() if epoch is None else epoch
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    try:
        restored = mngr.restore(epoch, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract), record=ocp.args.JsonRestore()))
    except ValueError as error:  # orbax lists every key of both trees: keep the first line
        reason = str(error).split(". Expected", 1)[0].split("\n", 1)[0]
        raise ValueError(f"checkpoint {mngr.directory}/{epoch}: its state does not fit this "
                         f"version's learner ({reason}); it was written by another version "
                         f"or config: train again in a new workdir") from None
    return restored.state, restored.record


def write_config(workdir: str, config: ml_collections.ConfigDict) -> None:
    """Stores the training config beside the checkpoints (atomically), so analysis code can
    rebuild the network without being told its sizes."""
    os.makedirs(workdir, exist_ok=True)
    path = os.path.join(workdir, "config.json")
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(config.to_json_best_effort(indent=2))
    os.replace(tmp, path)


def read_config(workdir: str) -> ml_collections.ConfigDict:
    path = os.path.join(workdir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(
            f"checkpoint={workdir!r}: no config.json there; pass the --workdir of a "
            f"train.py run")
    with open(path) as f:
        return ml_collections.ConfigDict(json.load(f))


def latest_stage(workdir: str) -> str:
    """The last stage with a checkpoint ('rl' after fine-tuning, else 'il')."""
    for stage in reversed(STAGES):
        if os.path.isdir(stage_dir(workdir, stage)) and manager(workdir, stage).latest_step() \
                is not None:
            return stage
    raise FileNotFoundError(f"checkpoint={workdir!r}: no checkpoint of any stage "
                            f"({', '.join(STAGES)}) under {stage_dir(workdir, '*')}")


def load_actor_params(workdir: str, stage: str | None = None):
    """(actor module, params of the policy the stage exports, record) of the stage's latest
    checkpoint."""
    from umpjax import training  # the trainers define what a stage's state looks like

    config = read_config(workdir)
    stage = latest_stage(workdir) if stage is None else stage
    mngr = manager(workdir, stage)
    if mngr.latest_step() is None:
        raise FileNotFoundError(f"checkpoint={workdir!r}: no '{stage}' checkpoint under "
                                f"{stage_dir(workdir, stage)}")
    actor, like = training.abstract_stage_state(config, stage)
    state, record = restore(mngr, like)
    return actor, state.policy_params, record


def load_policy(workdir: str, params, stage: str | None = None):
    """A trained GNN as a `umpjax.policies.Policy` for any world `params` (any N, ρ)."""
    from umpjax.policies import learned

    actor, actor_params, _ = load_actor_params(workdir, stage)
    return learned(actor.apply, actor_params)

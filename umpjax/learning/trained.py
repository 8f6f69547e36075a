"""The trained policies of a workdir: loaded as parameters or as a `Policy`, and exported.
It sits in `learning`, above `storage`, because a learner checkpoint is read back through
the learner that wrote it.

A stage's learner checkpoint restores into the abstract state of the stage's own `init`
(`stages.abstract_state`); an exported policy (`policies/<stage>`, what `pretrained/`
ships) into the abstract parameters of the actor alone (`stages.abstract_actor_params`).
The files are `umpjax.storage.checkpoints`' business.
"""

from __future__ import annotations

import os
import shutil

import jax
import jax.numpy as jnp

from umpjax.learning import hparams, stages
from umpjax.policies.network_params import NetworkParams
from umpjax.policies.policies import Policy, delayed
from umpjax.runtime.finite import nonfinite_leaves
from umpjax.storage import checkpoints, workdirs


def load_actor_params(workdir: str, stage: str | None = None, warn=checkpoints.warn):
    """(actor module, params of the policy `stage` exports, record) of the stage's latest
    intact checkpoint in `workdir`, or of its exported policy; `stage` None: the latest
    trained stage. A policy whose parameters are not finite is refused in one line; `warn`
    gets a line for each newer step that cannot be read (`checkpoints.restore`)."""
    if isinstance(jnp.zeros(()), jax.core.Tracer):  # inside jit: orbax cannot restore
        raise RuntimeError(
            "trained.load_policy: called inside jax.jit; load the policy once outside jit "
            "and pass or close over the result"
        )
    checkpoints.check_one_seed(workdir)
    config = checkpoints.read_config(workdir)
    stage = checkpoints.latest_stage(workdir) if stage is None else stage
    world = hparams.world_from_config(config.world)
    network = NetworkParams.from_config(config.network)
    actor = network.actor(world.max_speed, world.horizon, network.shield(world))
    if checkpoints.has_checkpoint(workdir, stage):
        learner = stages.make_stage(hparams.TrainingParams.from_config(config), stage)
        like = stages.abstract_state(learner, world)
        state, record = checkpoints.restore(checkpoints.manager(workdir, stage), like, warn=warn)
        params = state.policy_params
        where = f"{checkpoints.stage_dir(workdir, stage)}/{record['epoch']}"
    elif checkpoints.has_exported_policy(workdir, stage):
        params, record = checkpoints.restore_policy(
            workdir, stage, stages.abstract_actor_params(actor, world)
        )
        where = checkpoints.policy_dir(workdir, stage)
    else:
        raise FileNotFoundError(
            f"checkpoint={workdir!r}: no '{stage}' checkpoint under "
            f"{checkpoints.stage_dir(workdir, stage)}"
        )
    bad = nonfinite_leaves(params)
    if bad:
        raise ValueError(
            f"checkpoint {where}: the policy's parameters are not finite (NaN "
            f"or Inf in {bad[0]}); it diverged in training: train again with "
            f"other settings"
        )
    return actor, params, record


def load_policy(workdir: str, stage: str | None = None, comm_steps: int = 0) -> Policy:
    """A trained GNN of `workdir` as a `umpjax.policies.policies.Policy`, for a world of any N and ρ
    with the sensing it was trained with (`stage` None: the latest trained stage);
    comm_steps > 0: messages cross one edge per round, a round every comm_steps steps
    (`policies.delayed`)."""
    actor, actor_params, _ = load_actor_params(workdir, stage)
    return delayed(actor, actor_params, comm_steps)


def export_policies(workdir: str, out: str) -> list[str]:
    """Writes `out` as an exported workdir of `workdir`'s trained policies: config.json,
    `policies/<stage>/{params,record.json}` per stage, and the training logs and curves.
    Returns the stages exported. `out` must not exist yet (nothing is overwritten), nor
    lie inside a workdir's checkpoints or policies; a failed export leaves nothing."""
    if not os.path.isfile(os.path.join(workdir, "config.json")):
        missing = "no such directory" if not os.path.isdir(workdir) else "no config.json there"
        raise FileNotFoundError(
            f"workdir={workdir!r}: {missing}; pass the --workdir of a train.py run"
        )
    checkpoints.check_one_seed(workdir)
    owner = training_owner(workdir)
    if owner is not None:
        raise ValueError(
            f"workdir={workdir!r}: in use by process {owner}, a training still running; "
            f"export it when it has finished"
        )
    exported = [stage for stage in stages.REGISTRY if checkpoints.has_checkpoint(workdir, stage)]
    if not exported:
        checkpoints.latest_stage(workdir)  # raises the one-line error when there is no policy
        raise ValueError(
            f"workdir={workdir!r}: is an exported workdir already (policies/, no learner "
            f"checkpoints): copy it instead; export the --workdir of a train.py run"
        )
    if os.path.exists(out):
        raise FileExistsError(f"out={out!r}: exists; export into a new directory")
    inside = _checkpoint_tree(out)
    if inside:
        raise ValueError(
            f"out={out!r}: is inside {inside}, a workdir's own checkpoints; export elsewhere"
        )
    out = os.path.abspath(out)
    # Written whole beside `out`, then moved there (`workdirs.staged`).
    with workdirs.staged(os.path.dirname(out)) as staging:
        tmp = os.path.join(staging, os.path.basename(out))
        os.makedirs(tmp)
        shutil.copy(os.path.join(workdir, "config.json"), tmp)
        for stage in exported:
            checkpoints.save_policy(tmp, stage, *_newest_policy(workdir, stage))
            for extra in (os.path.join("logs", "{}.csv"), "training_{}.png"):
                source = checkpoints.stage_path(workdir, extra, stage)
                if os.path.exists(source):
                    target = os.path.join(tmp, extra.format(stage))
                    os.makedirs(os.path.dirname(target), exist_ok=True)
                    shutil.copy(source, target)
    return exported


def training_owner(workdir: str) -> int | None:
    """The pid of the training that holds `workdir`'s lock, or the lock of the multi-seed
    training whose `seed_<seed>` workdir it is; None if none runs."""
    top = os.path.dirname(os.path.abspath(workdir))
    owner = workdirs.lock_owner(workdir)
    if owner is None and os.path.basename(os.path.abspath(workdir)).startswith("seed_"):
        owner = workdirs.lock_owner(top)
    return owner


def _newest_policy(workdir: str, stage: str) -> tuple:
    """(params, record) of the policy of `stage`'s newest checkpoint step, which an export
    ships beside logs to that epoch; ValueError in one line if that step cannot be read
    (an older one would be shipped beside logs that go further)."""
    skipped = []
    _, params, record = load_actor_params(workdir, stage, warn=skipped.append)
    if skipped:
        unreadable = skipped[0].removeprefix("warning: ").rpartition("; using step")[0]
        raise ValueError(
            f"{unreadable}; nothing exported: the newest intact step, {record['epoch']}, "
            f"is older than the logs; train again (it resumes from step {record['epoch']}), "
            f"then export"
        )
    return params, record


def _checkpoint_tree(path: str) -> str | None:
    """The `checkpoints/` or `policies/` folder of a workdir (a folder beside a
    config.json) that `path` lies in, if any."""
    path = os.path.realpath(path)
    while os.path.dirname(path) != path:
        parent = os.path.dirname(path)
        if os.path.basename(path) in ("checkpoints", "policies") and os.path.exists(
            os.path.join(parent, "config.json")
        ):
            return path
        path = parent
    return None

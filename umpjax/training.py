"""The training loop that owns a workdir: stages (IL, then RL), compiled chunks of epochs,
checkpoints, resume, progress, CSV and TensorBoard logs (tensorboardX), the Fig. 2 curves.

Python only runs between chunks: each chunk of `epochs_per_chunk` epochs is one compiled
call; after it the metrics are logged and the stage's whole state is checkpointed, so a
killed run started again with the same workdir resumes at the last chunk boundary and ends
with the same numbers as an uninterrupted run.
"""

from __future__ import annotations

import csv
import io
import os
import sys
import time

import jax
import ml_collections
import numpy as np
from PIL import Image
from tensorboardX import SummaryWriter
from tensorboardX.proto.summary_pb2 import Summary

from umpjax import (
    checkpoints,
    finite,
    hparams,
    memory,
    plots,
    policies,
    progress,
    reporting,
    rollout,
    stages,
    trained,
    workdirs,
)
from umpjax.world import WorldParams

# The held-out numbers a stage's hparams entry reports (TensorBoard's HPARAMS tab).
HPARAM_METRICS = ("discounted_coverage", "collisions")


def world_from_config(config) -> WorldParams:
    return hparams.world_from_config(config.world)


def stage_key(seed: int, stage: str) -> jax.Array:
    """The PRNG key a stage starts from: the seed folded with the stage's index in
    `checkpoints.STAGES`, so every stage draws its own numbers."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), checkpoints.STAGES.index(stage))


def _format_duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return (
        f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
        if seconds >= 3600
        else f"{seconds // 60}m{seconds % 60:02d}s"
    )


def _write_csv(path: str, history: list[dict]) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(history[0]))
        writer.writeheader()
        writer.writerows(history)
    os.replace(tmp, path)


def _metrics_line(row) -> str:
    """The metrics of an epoch that the progress shows."""
    return "  ".join(
        f"{name} {row[name]:.4g}"
        for name in (
            "loss",
            "critic_loss",
            "actor_loss",
            "bc_loss",
            "q",
            "reward",
            "cost",
            "discounted_coverage",
            "collisions",
        )
        if name in row
    )


def _stage_hparams(config, stage: str) -> dict:
    """The config as TensorBoard hparams: the world, the network, the run fields and this
    stage's block (not the other stages'), flattened to `block.field`, each value a
    bool, int, float or str."""
    flat = {}

    def visit(prefix, tree):
        for name, value in tree.items():
            if isinstance(value, dict):
                if prefix or name not in checkpoints.STAGES or name == stage:
                    visit(f"{prefix}{name}.", value)
            else:
                flat[prefix + name] = (
                    value if isinstance(value, (bool, int, float, str)) else str(value)
                )

    visit("", config.to_dict())
    return flat


def _log_stage_end(writer, config, stage, learner, state, world, csv_path, workdir, history):
    """What a finished stage adds to TensorBoard: the Fig. 2 curves (also written as
    `training_<stage>.png`), a GIF of one rollout of the exported policy (also written
    beside the events), and the stage's hparams with its final held-out numbers."""
    epoch = history[-1]["epoch"]
    figure = plots.training_curves_figure(csv_path)
    plots.save_figure(figure, os.path.join(workdir, f"training_{stage}.png"))
    writer.add_figure("training_curves", figure, epoch, close=False)
    simulate = jax.jit(
        lambda params, key: rollout.rollout(
            policies.learned(learner.actor.apply, params), key, world, record_positions=True
        )
    )
    trajectory = jax.device_get(simulate(state.policy_params, jax.random.PRNGKey(config.eval_seed)))
    path = reporting.write_gif(stage, world, trajectory.positions, trajectory.goals, writer.logdir)
    with open(path, "rb") as f:
        gif = f.read()
    width, height = Image.open(io.BytesIO(gif)).size
    # add_video would encode the frames again through moviepy: the GIF is already drawn.
    image = Summary.Image(height=height, width=width, colorspace=3, encoded_image_string=gif)
    writer.file_writer.add_summary(
        Summary(value=[Summary.Value(tag="rollout", image=image)]), epoch
    )
    writer.add_hparams(
        _stage_hparams(config, stage),
        {f"hparams/{name}": history[-1][name] for name in HPARAM_METRICS if name in history[-1]},
        name="hparams",
        global_step=epoch,
    )


def _divergence(stage: str, epoch: int, metrics: dict, state) -> str | None:
    """The one-line reason to stop after a chunk that ended at `epoch`, if a metric or a
    float of the learner state (parameters, optimizer moments) is not finite; None if all
    are."""
    first = finite.first_nonfinite_epoch(metrics)
    epochs = len(next(iter(metrics.values())))
    if first is not None:
        index, name, value = first
        return f"{stage} epoch {epoch - epochs + index + 1}: {name}={value}"
    # Everything but the replay buffer, which holds world states (and can be large).
    bad = finite.nonfinite_leaves(
        {name: getattr(state, name) for name in state._fields if name != "buffer"}
    )
    return f"{stage} epoch {epoch}: {bad[0]} holds NaN or Inf" if bad else None


def _check_upstream(stage: str, workdir: str, recorded, upstream) -> None:
    if recorded is not None and upstream is not None and recorded != upstream:
        raise ValueError(
            f"{stage}: trained from {recorded['stage']} epoch {recorded['epoch']}, but "
            f"{upstream['stage']}'s checkpoint in {workdir} is now epoch "
            f"{upstream['epoch']}: the stages are out of step; train {stage} in a new "
            f"workdir"
        )


def run_stage(
    config,
    stage: str,
    workdir: str,
    world: WorldParams,
    init_actor_params=None,
    upstream: dict | None = None,
):
    """Trains one stage to its last epoch, resuming from its newest intact checkpoint.
    Returns the params of the policy it exports.

    upstream: {'stage', 'epoch'} of the checkpoint `init_actor_params` come from; recorded
    with every checkpoint, and a resumed stage refuses another upstream. Stops with a
    one-line ValueError at the first chunk whose metrics or parameters are not finite,
    before checkpointing it: the last finite checkpoint stays the latest.
    """
    learner = stages.make_stage(config, stage, world)
    total = learner.epochs
    state = learner.init(stage_key(config.seed, stage), init_actor_params)
    mngr = checkpoints.manager(workdir, stage)
    history: list[dict] = []
    if mngr.latest_step() is not None:
        state, record = checkpoints.restore(mngr, state)
        checkpoints.discard_after(mngr, record["epoch"])
        _check_upstream(stage, workdir, record.get("upstream"), upstream)
        history = record["history"]
        print(f"[{stage}] resumed from epoch {record['epoch']} in {workdir}", flush=True)
    logdir = os.path.join(workdir, "logs")
    os.makedirs(logdir, exist_ok=True)
    csv_path = os.path.join(logdir, f"{stage}.csv")
    if history:  # a run killed between a checkpoint and its CSV row loses no row
        _write_csv(csv_path, history)
    epoch = int(state.epoch)
    if epoch >= total:
        print(f"[{stage}] already complete ({epoch}/{total} epochs)", flush=True)
        return state.policy_params

    writer = SummaryWriter(os.path.join(logdir, stage))
    writer.add_text("config", "```\n" + config.to_json_best_effort(indent=2) + "\n```", epoch)
    chunk = config.epochs_per_chunk
    started, done_here = time.time(), 0
    with progress.Bar(f"[{stage}]", total, epoch, "epochs") as bar:
        while epoch < total:
            epochs = min(chunk, total - epoch)
            state, metrics = learner.train_chunk(state, epochs)
            metrics = jax.device_get(metrics)
            diverged = _divergence(stage, epoch + epochs, metrics, state)
            if diverged:
                writer.close()
                raise ValueError(
                    f"{diverged}: training diverged; stopped, and the last finite "
                    f"checkpoint ({stage} epoch {epoch}) stays the latest: lower "
                    f"the learning rates or change the config"
                )
            for i in range(epochs):
                row = {"epoch": epoch + i + 1}
                row.update({name: float(np.asarray(v)[i]) for name, v in sorted(metrics.items())})
                history.append(row)
                for name, value in row.items():
                    if name != "epoch":
                        writer.add_scalar(f"{stage}/{name}", value, row["epoch"])
            epoch += epochs
            done_here += epochs
            checkpoints.save(
                mngr, epoch, state, {"epoch": epoch, "history": history, "upstream": upstream}
            )
            _write_csv(csv_path, history)
            writer.flush()
            rate = done_here / (time.time() - started)
            shown = _metrics_line(history[-1])
            bar.update(
                epoch,
                f"[{stage}] epoch {epoch}/{total}  {shown}  {rate:.2f} epochs/s  ETA "
                f"{_format_duration((total - epoch) / rate)}",
                status=shown,
            )
    print(
        f"[{stage}] finished {done_here} epochs in {_format_duration(time.time() - started)}",
        flush=True,
    )
    _log_stage_end(writer, config, stage, learner, state, world, csv_path, workdir, history)
    writer.close()
    return state.policy_params


def _check_owned_config(
    workdir: str, params: hparams.TrainingParams, allow_config_change: bool
) -> None:
    """A workdir owns the config it was trained with: refuses a config that differs in a
    field that changes the numbers of a stage already trained there (logging fields
    only with `allow_config_change`). Blocks of stages not trained yet may change."""
    path = os.path.join(workdir, "config.json")
    if not os.path.exists(path):
        return
    try:
        old = hparams.TrainingParams.from_config(checkpoints.read_config(workdir))
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    trained = checkpoints.trained_stages(workdir)
    if not trained:  # killed before its first checkpoint: nothing to keep consistent
        return
    changed = hparams.differences(old, params, trained)
    allowed = hparams.LOGGING_FIELDS if allow_config_change else ()
    refused = {name: values for name, values in changed.items() if name not in allowed}
    if refused:
        hint = (
            ("; --allow_config_change lets " + ", ".join(hparams.LOGGING_FIELDS) + " change")
            if set(refused) & set(hparams.LOGGING_FIELDS)
            else ""
        )
        raise ValueError(
            f"workdir={workdir!r} was trained with another config: "
            + ", ".join(f"{name}={new!r} (was {old!r})" for name, (old, new) in refused.items())
            + f"; train in a new workdir, or rerun with the config in {path}{hint}"
        )


def train_and_evaluate(
    config: ml_collections.ConfigDict, workdir: str, allow_config_change: bool = False
) -> None:
    """Runs every stage of `config.stages` in order in one workdir (resumable anywhere).

    Everything is checked before anything is written: every field of the config, the
    estimated peak memory, the workdir (a writable directory, not in use by another run,
    and trained so far with this config). Raises ValueError with one line.
    """
    params = hparams.TrainingParams.from_config(config)
    world, stages = params.world, params.stages
    memory.check(
        max(
            memory.stage_bytes(world, params.blocks[stage], params.run.eval_sims)
            for stage in stages
        ),
        f"world.n_agents={world.n_agents}",
        f"world.n_agents or the trajectories, buffer_size, batch_size of {', '.join(stages)}",
    )
    with workdirs.lock(workdir):
        _check_owned_config(workdir, params, allow_config_change)
        checkpoints.write_config(workdir, config)
        print(
            f"training {', '.join(stages)} in {workdir}: N={world.n_agents} "
            f"density={world.density} w={world.width:.2f} T={world.horizon} "
            f"on {jax.devices()[0].platform}",
            flush=True,
        )
        for stage in stages:
            upstream, actor_params = params.blocks[stage].starts_from, None
            if upstream is not None:
                _, actor_params, record = trained.load_actor_params(workdir, upstream)
                upstream = {"stage": upstream, "epoch": record["epoch"]}
            run_stage(config, stage, workdir, world, actor_params, upstream)
    sys.stdout.flush()

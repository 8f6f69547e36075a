"""The training loop that owns a workdir: stages (IL, then RL), compiled chunks of epochs,
checkpoints, resume, progress, CSV and TensorBoard logs (tensorboardX), the Fig. 2 curves.

Python only runs between chunks: each chunk of `epochs_per_chunk` epochs is one compiled
call; after it the metrics are logged and the stage's whole state is checkpointed, so a
killed run started again with the same workdir resumes at the last chunk boundary and ends
with the same numbers as an uninterrupted run. `run_stage` is that loop; it hands the logs
to the run's one writer (`training_log`), the seeds to `seed_stack` and the checkpoints to
`stage_checkpoints`.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import jax
import ml_collections
import numpy as np

from umpjax.evaluation import memory
from umpjax.learning import hparams, stages, trained
from umpjax.runtime import devices, finite
from umpjax.seed_stack import Seeds, slice_seed, stack
from umpjax.sim.world import WorldParams
from umpjax.stage_checkpoints import StageCheckpoints
from umpjax.storage import checkpoints, workdirs
from umpjax.training_log import Estimate, TrainingLog, format_duration, say, seed_config


def world_from_config(config) -> WorldParams:
    return hparams.world_from_config(config.world)


def stage_key(seed: int, stage: str) -> jax.Array:
    """The PRNG key a stage starts from: the seed folded with the stage's fixed
    `StageSpec.key`, so every stage draws its own numbers, whatever the import order."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), stages.REGISTRY[stage].key)


def _seed_workdirs(workdir: str, run: hparams.RunParams) -> list[str]:
    """Each seed's workdir (`checkpoints.seed_workdirs`) of the run fields `run`."""
    return checkpoints.seed_workdirs(workdir, dataclasses.asdict(run))


def _compile(label: str, train_chunk, state, epochs: int) -> float:
    """Compiles (or loads from the compile cache) `train_chunk` for chunks of `epochs`,
    saying so and how long it took (the first call of a chunk size would compile silently);
    returns the seconds. A stage's `train_chunk` is a jit; anything else is left as is."""
    if not hasattr(train_chunk, "lower"):
        return 0.0
    say(f"[{label}] compiling a chunk of {epochs} epoch(s) …", flush=True)
    start = time.time()
    train_chunk.lower(state, epochs).compile()  # jit's own cache: the call compiles nothing
    seconds = time.time() - start
    say(f"[{label}] compiled in {format_duration(seconds)}", flush=True)
    return seconds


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


def _check_finite(stage, epoch, epochs, metrics, state, seeds: Seeds) -> None:
    """ValueError in one line if the chunk of `epochs` after `epoch` diverged in a seed."""
    for seed, s in zip(seeds.numbers, seeds.index):
        name = stage if s is None else f"{stage} seed {seed}"
        diverged = _divergence(name, epoch + epochs, slice_seed(metrics, s), slice_seed(state, s))
        if diverged:
            raise ValueError(
                f"{diverged}: training diverged; stopped, and the last finite "
                f"checkpoint ({stage} epoch {epoch}) stays the latest: lower "
                f"the learning rates or change the config"
            )


def run_stage(
    params: hparams.TrainingParams,
    stage: str,
    workdir: str,
    log: TrainingLog,
    init_actor_params=None,
    upstream: dict | None = None,
):
    """Trains one stage of the validated training config `params` to its last epoch,
    resuming from its newest intact checkpoint, and hands every chunk to `log`, the run's
    writer (CSV, TensorBoard, progress). Returns the params of the policy it exports.

    With `run.num_seeds` = S > 1, the S seeds train side by side (`seed_stack.Seeds`: one
    compiled `vmap` of the stage's chunk); each seed checkpoints and logs into its own
    `seed_<seed>` workdir (`checkpoints.seed_workdirs`), `init_actor_params` and the
    result are stacked too.

    upstream: {'stage', 'epoch'} of the checkpoint `init_actor_params` come from; recorded
    with every checkpoint, and a resumed stage refuses another upstream. Stops with a
    one-line ValueError at the first chunk whose metrics or parameters are not finite,
    before checkpointing it: the last finite checkpoint stays the latest.
    """
    run = params.run
    learner = stages.make_stage(params, stage)
    total = learner.epochs
    seeds = Seeds(run.seed, tuple(_seed_workdirs(workdir, run)))
    saved = StageCheckpoints(stage, workdir, seeds, upstream)
    keys = [stage_key(seed, stage) for seed in seeds.numbers]
    states, histories = saved.restore(seeds.init(learner, keys, init_actor_params), say)
    state, train_chunk = seeds.stack(states), seeds.chunk(learner.train_chunk)
    stage_log = log.stage(stage, seeds, total, histories)
    epoch = int(np.min(state.epoch))
    if epoch >= total and not stage_log.unlogged:
        say(f"[{stage}] already complete ({epoch}/{total} epochs)", flush=True)
        return state.policy_params
    workdirs.resumes_at(f"{stage} epoch {epoch}")  # the newest checkpoint
    try:
        with stage_log.running(epoch):
            with stage_log.progress_bar(epoch):
                compiled = set()
                while epoch < total:
                    epochs = min(run.epochs_per_chunk, total - epoch)
                    if epochs not in compiled:
                        stage_log.compiled(_compile(stage_log.label, train_chunk, state, epochs))
                        compiled.add(epochs)
                    state, metrics = train_chunk(state, epochs)
                    metrics = jax.device_get(metrics)
                    _check_finite(stage, epoch, epochs, metrics, state, seeds)
                    for history, rows in zip(histories, seeds.rows(epoch, epochs, metrics)):
                        history.extend(rows)
                    epoch += epochs
                    saved.save(epoch, state, histories, stage_log.write_rows)
                    stage_log.chunk(epoch, epochs, histories)
            stage_log.finish(learner, params.world, epoch, state.policy_params, histories)
        return state.policy_params
    finally:
        workdirs.resumes_at("")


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
        old_config = checkpoints.read_config(workdir)
        old = hparams.TrainingParams.from_config(old_config)
    except (ValueError, TypeError, AttributeError, KeyError) as error:  # a hand-edited file
        raise ValueError(
            f"{path}: not a training config of this version ({type(error).__name__}: "
            f"{error}); restore the file, or train in a new workdir"
        ) from None
    trained = [
        stage
        for stage in stages.REGISTRY
        if any(
            checkpoints.has_policy(d, stage) for d in checkpoints.seed_workdirs(workdir, old_config)
        )
    ]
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
    world, names, seeds = params.world, params.stages, params.run.num_seeds
    for stage in names:  # the batches split over the devices (ValueError in one line)
        for name, size in params.blocks[stage].split_batches().items():
            devices.check_split(name, size)
    per_seed = max(
        memory.stage_bytes(world, params.blocks[stage], params.run.eval_sims) for stage in names
    )
    memory.check(
        per_seed,
        f"world.n_agents={world.n_agents}",
        f"world.n_agents or the trajectories, buffer_size, batch_size of {', '.join(names)}",
    )
    memory.check(seeds * per_seed, f"num_seeds={seeds}", "num_seeds")
    with workdirs.lock(workdir, hold=devices.is_writer()):
        _check_owned_config(workdir, params, allow_config_change)
        if devices.is_writer():  # the lock is ours: nobody writes these
            for path in workdirs.clean_temporaries(workdir):
                say(f"removed {path}, left by a run that was killed", flush=True)
        dirs = _seed_workdirs(workdir, params.run)
        if devices.is_writer():
            checkpoints.write_config(workdir, config)
        if devices.is_writer() and seeds > 1:  # each seed's workdir: a one-seed workdir
            for i, d in enumerate(dirs):
                checkpoints.write_config(d, seed_config(config, params.run.seed + i))
        say(
            f"training {', '.join(names)} in {workdir}: N={world.n_agents} "
            f"density={world.density} w={world.width:.2f} T={world.horizon} "
            f"on {devices.count()} {jax.devices()[0].platform} device(s)"
            + (f", seeds {params.run.seed}..{params.run.seed + seeds - 1}" if seeds > 1 else ""),
            flush=True,
        )
        estimate = Estimate({stage: params.blocks[stage].epochs for stage in names})
        log = TrainingLog(config, params.run.eval_seed, estimate)
        for stage in names:
            upstream, actor_params = stages.REGISTRY[stage].starts_from, None
            if upstream is not None:
                loaded = [trained.load_actor_params(d, upstream) for d in dirs]
                actor_params = [p for _, p, _ in loaded]
                actor_params = actor_params[0] if seeds == 1 else stack(actor_params)
                upstream = {"stage": upstream, "epoch": loaded[0][2]["epoch"]}
            run_stage(params, stage, workdir, log, actor_params, upstream)
    sys.stdout.flush()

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
import jax.numpy as jnp
import ml_collections
import numpy as np
from PIL import Image
from tensorboardX import SummaryWriter
from tensorboardX.proto.summary_pb2 import Summary

from umpjax.evaluation import memory
from umpjax.learning import hparams, stages
from umpjax.policies import policies, rollout
from umpjax.reporting import charts, gifs, training_curves
from umpjax.runtime import devices, finite, progress
from umpjax.sim.world import WorldParams
from umpjax.storage import checkpoints, trained, workdirs

# The held-out numbers a stage's hparams entry reports (TensorBoard's HPARAMS tab).
HPARAM_METRICS = ("discounted_coverage", "collisions")


def world_from_config(config) -> WorldParams:
    return hparams.world_from_config(config.world)


def stage_key(seed: int, stage: str) -> jax.Array:
    """The PRNG key a stage starts from: the seed folded with the stage's fixed
    `StageSpec.key`, so every stage draws its own numbers, whatever the import order."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), stages.REGISTRY[stage].key)


def _print(*args, **kwargs) -> None:
    """`print` on process 0 only: every process of a multi-process run runs this loop."""
    if devices.is_writer():
        print(*args, **kwargs)


def _format_duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return (
        f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
        if seconds >= 3600
        else f"{seconds // 60}m{seconds % 60:02d}s"
    )


# Where a run's estimate on a CPU exceeds this, it names the variant that fits one.
CPU_LONG_SECONDS = 2 * 3600
CPU_VARIANT = (
    "configs/il_rl.py:edge fits a CPU: IL 14 min + APG 32 min on one core (:wide, twice as "
    "wide and at the paper's rows, IL 38 min + APG 39 min; docs/experiments.md)"
)


def _compile(label: str, train_chunk, state, epochs: int) -> float:
    """Compiles (or loads from the compile cache) `train_chunk` for chunks of `epochs`,
    saying so and how long it took (the first call of a chunk size would compile silently);
    returns the seconds. A stage's `train_chunk` is a jit; anything else is left as is."""
    if not hasattr(train_chunk, "lower"):
        return 0.0
    _print(f"[{label}] compiling a chunk of {epochs} epoch(s) …", flush=True)
    start = time.time()
    train_chunk.lower(state, epochs).compile()  # jit's own cache: the call compiles nothing
    seconds = time.time() - start
    _print(f"[{label}] compiled in {_format_duration(seconds)}", flush=True)
    return seconds


class Estimate:
    """What a run will cost: after each stage's first chunk, the time left of the stage and
    of the run (at least that of the stage, while a later stage has not been timed), and,
    once, where it exceeds `CPU_LONG_SECONDS` on a CPU, the variant that fits one.

    `epochs`: every stage of the run, in order, to its number of epochs."""

    def __init__(self, epochs: dict[str, int]):
        self.epochs = dict(epochs)
        self.warned = False

    def lines(self, stage: str, seconds_per_epoch: float, epoch: int, platform: str) -> list:
        names = list(self.epochs)
        later = names[names.index(stage) + 1 :]
        left = (self.epochs[stage] - epoch) * seconds_per_epoch
        run = f"the run {_format_duration(left)}"
        if later:
            untimed = ", ".join(f"{name}'s {self.epochs[name]} epochs" for name in later)
            run = f"the run at least {_format_duration(left)} ({untimed} not timed yet)"
        lines = [
            f"[{stage}] {seconds_per_epoch:.3g} s an epoch: ETA {stage} "
            f"{_format_duration(left)}, {run}"
        ]
        if platform == "cpu" and left > CPU_LONG_SECONDS and not self.warned:
            self.warned = True
            lines.append(f"[{stage}] more than 2 hours on this CPU: {CPU_VARIANT}")
        return lines


def _write_csv(path: str, history: list[dict]) -> None:
    with workdirs.atomic_write(path, newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(history[0]))
        writer.writeheader()
        writer.writerows(history)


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
                if prefix or name not in stages.REGISTRY or name == stage:
                    visit(f"{prefix}{name}.", value)
            else:
                flat[prefix + name] = (
                    value if isinstance(value, (bool, int, float, str)) else str(value)
                )

    visit("", config.to_dict())
    return flat


def _stage_rollout(learner, world: WorldParams):
    """jit of one recorded rollout of `learner`'s actor with given params: the GIF of
    `_log_stage_end`, compiled once for every seed of a stage."""
    return jax.jit(
        lambda params, key: rollout.rollout(
            policies.actor_policy(learner.actor, params), key, world, record_positions=True
        )
    )


def _log_stage_end(
    writer, config, stage, simulate, policy_params, world, csv_path, workdir, history
):
    """What a finished stage adds to TensorBoard: the Fig. 2 curves (also written as
    `training_<stage>.png`), a GIF of one rollout of the exported policy (also written
    beside the events), and the stage's hparams with its final held-out numbers.

    `simulate` is `_stage_rollout`'s; `policy_params` are on the host (one seed's): the
    rollout runs on this process's default device alone, so process 0 logs without the
    other processes. Each file is written atomically, and `training_<stage>.png` last: it
    marks the stage's logging done (`_stage_logged`), so a run interrupted here writes it
    all again when resumed."""
    epoch = history[-1]["epoch"]
    figure = training_curves.training_curves_figure(csv_path)
    writer.add_figure("training_curves", figure, epoch, close=False)
    trajectory = jax.device_get(simulate(policy_params, jax.random.PRNGKey(config.eval_seed)))
    path = gifs.write_gif(stage, world, trajectory.positions, trajectory.goals, writer.logdir)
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
    writer.flush()
    charts.save_figure(figure, os.path.join(workdir, f"training_{stage}.png"))


def _stage_logged(workdir: str, stage: str) -> bool:
    """Whether the end of `stage` was logged in `workdir` (`_log_stage_end` ran to its end)."""
    return os.path.exists(os.path.join(workdir, f"training_{stage}.png"))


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


def _stack(trees: list):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def _seed_slice(tree, index: int | None):
    return tree if index is None else jax.tree.map(lambda x: x[index], tree)


def _restore(mngrs: list, likes: list, stage: str, workdir: str, upstream):
    """(states, histories) of every seed at the newest epoch all of them reached (a run
    killed between two seeds' saves left one seed a chunk ahead); (None, None) when some
    seed has no checkpoint yet (the others' first steps are deleted and written again)."""
    if any(mngr.latest_step() is None for mngr in mngrs):
        for mngr in mngrs:
            checkpoints.discard_after(mngr, 0)
        return None, None
    restored = [checkpoints.restore(mngr, like) for mngr, like in zip(mngrs, likes)]
    epoch = min(record["epoch"] for _, record in restored)
    restored = [
        (state, record) if record["epoch"] == epoch else checkpoints.restore(mngr, like, epoch)
        for (state, record), mngr, like in zip(restored, mngrs, likes)
    ]
    for mngr, (_, record) in zip(mngrs, restored):
        checkpoints.discard_after(mngr, epoch)
        _check_upstream(stage, workdir, record.get("upstream"), upstream)
    _print(f"[{stage}] resumed from epoch {epoch} in {workdir}", flush=True)
    return [state for state, _ in restored], [record["history"] for _, record in restored]


def _check_finite(stage, epoch, epochs, metrics, state, index, seed) -> None:
    """ValueError in one line if the chunk of `epochs` after `epoch` diverged in a seed."""
    for i, s in enumerate(index):
        name = stage if s is None else f"{stage} seed {seed + i}"
        diverged = _divergence(name, epoch + epochs, _seed_slice(metrics, s), _seed_slice(state, s))
        if diverged:
            raise ValueError(
                f"{diverged}: training diverged; stopped, and the last finite "
                f"checkpoint ({stage} epoch {epoch}) stays the latest: lower "
                f"the learning rates or change the config"
            )


def _record(stage, epoch, epochs, metrics, index, histories, writers) -> None:
    """Appends each seed's rows of the chunk of `epochs` after `epoch` to its history and
    its TensorBoard scalars."""
    for s, history in zip(index, histories):
        seed_metrics = _seed_slice(metrics, s)
        for i in range(epochs):
            row = {"epoch": epoch + i + 1}
            row.update({name: float(np.asarray(v)[i]) for name, v in sorted(seed_metrics.items())})
            history.append(row)
    for history, writer in zip(histories, writers):
        for row in history[-epochs:]:
            for name, value in row.items():
                if name != "epoch":
                    writer.add_scalar(f"{stage}/{name}", value, row["epoch"])


def _save(stage, epoch, state, index, mngrs, histories, csv_paths, upstream) -> None:
    """Every seed's checkpoint step `epoch` and CSV rows (process 0's), or none: the newest
    checkpoint, where an interrupted run resumes."""
    with workdirs.uninterrupted():
        for s, mngr, history, csv_path in zip(index, mngrs, histories, csv_paths):
            checkpoints.save(
                mngr,
                epoch,
                _seed_slice(state, s),
                {"epoch": epoch, "history": history, "upstream": upstream},
            )
            if devices.is_writer():
                _write_csv(csv_path, history)
        workdirs.resumes_at(f"{stage} epoch {epoch}")


def run_stage(
    params: hparams.TrainingParams,
    config,
    stage: str,
    workdir: str,
    init_actor_params=None,
    upstream: dict | None = None,
    estimate: Estimate | None = None,
):
    """Trains one stage of the validated training config `params` to its last epoch,
    resuming from its newest intact checkpoint. Returns the params of the policy it
    exports. `config`, the ConfigDict `params` came from, is what the logs record.

    With `run.num_seeds` = S > 1, the S seeds train side by side: their learner states
    are stacked on a leading seed axis and every chunk is one compiled `vmap` of the
    stage's chunk; each seed checkpoints and logs into its own `seed_<seed>` workdir
    (`checkpoints.seed_workdirs`), `init_actor_params` and the result are stacked too.

    upstream: {'stage', 'epoch'} of the checkpoint `init_actor_params` come from; recorded
    with every checkpoint, and a resumed stage refuses another upstream. Stops with a
    one-line ValueError at the first chunk whose metrics or parameters are not finite,
    before checkpointing it: the last finite checkpoint stays the latest. `estimate`
    (the run's `Estimate`; by default one of this stage alone) says after the first chunk
    what the stage and the run will cost.
    """
    world, run = params.world, params.run
    learner = stages.make_stage(params, stage)
    total = learner.epochs
    dirs = checkpoints.seed_workdirs(workdir, config)
    seeds = len(dirs)
    index = [None] if seeds == 1 else list(range(seeds))  # each seed's slice of the state
    states = [
        learner.init(stage_key(run.seed + i, stage), _seed_slice(init_actor_params, s))
        for i, s in enumerate(index)
    ]
    mngrs = [checkpoints.manager(d, stage) for d in dirs]
    restored, histories = _restore(mngrs, states, stage, workdir, upstream)
    states, histories = restored or states, histories or [[] for _ in dirs]
    # Replicated on every device; each chunk splits its batches (docs/design.md §19).
    state = devices.replicated(states[0] if seeds == 1 else _stack(states))
    train_chunk = learner.train_chunk
    if seeds > 1:

        def seeds_chunk(state, epochs: int):  # one compiled program for all seeds
            return jax.vmap(lambda s: learner.train_chunk(s, epochs))(state)

        train_chunk = jax.jit(seeds_chunk, static_argnums=1, donate_argnums=0)
    write = devices.is_writer()  # logs and curves: process 0 only
    csv_paths = [os.path.join(d, "logs", f"{stage}.csv") for d in dirs]
    for path, history in zip(csv_paths, histories):
        if write:
            os.makedirs(os.path.dirname(path), exist_ok=True)
        if write and history:  # a run killed between a checkpoint and its CSV row loses no row
            _write_csv(path, history)
    epoch = int(np.min(state.epoch))
    # A stage interrupted (or failed) in its final logging is complete but not logged: the
    # logging runs again (process 0's).
    unlogged = [d for d in dirs if not _stage_logged(d, stage)] if write else []
    if epoch >= total and not unlogged:
        _print(f"[{stage}] already complete ({epoch}/{total} epochs)", flush=True)
        return state.policy_params

    # Each seed's stream gets its own writer: scalars, the config it trained with (that
    # seed's config.json), and at the end its curves, GIF and hparams. Process 0 only.
    seed_configs = [config] if seeds == 1 else [_seed_config(config, run.seed + i) for i in index]
    writers = [SummaryWriter(os.path.join(d, "logs", stage)) for d in dirs] if write else []
    workdirs.resumes_at(f"{stage} epoch {epoch}")  # the newest checkpoint
    platform = jax.devices()[0].platform
    estimate = estimate or Estimate({stage: total})
    try:
        for writer, seed_config in zip(writers, seed_configs):
            writer.add_text(
                "config", "```\n" + seed_config.to_json_best_effort(indent=2) + "\n```", epoch
            )
        chunk, compiled = run.epochs_per_chunk, set()
        started, compiling, done_here = time.time(), 0.0, 0
        label = stage if seeds == 1 else f"{stage} mean of {seeds} seeds"
        with progress.Bar(
            f"[{label}]", total, epoch, "epochs", enabled=write and epoch < total
        ) as bar:
            while epoch < total:
                epochs = min(chunk, total - epoch)
                if epochs not in compiled:
                    compiling += _compile(label, train_chunk, state, epochs)
                    compiled.add(epochs)
                state, metrics = train_chunk(state, epochs)
                metrics = jax.device_get(metrics)
                _check_finite(stage, epoch, epochs, metrics, state, index, run.seed)
                _record(stage, epoch, epochs, metrics, index, histories, writers)
                epoch += epochs
                _save(stage, epoch, state, index, mngrs, histories, csv_paths, upstream)
                for writer in writers:
                    writer.flush()
                seconds = max(time.time() - started - compiling, 1e-6)
                seconds_per_epoch = seconds / (done_here + epochs)
                if not done_here:
                    for line in estimate.lines(stage, seconds_per_epoch, epoch, platform):
                        _print(line, flush=True)
                done_here += epochs
                mean = {k: float(np.mean([h[-1][k] for h in histories])) for k in histories[0][-1]}
                shown = _metrics_line(mean)
                bar.update(
                    epoch,
                    f"[{label}] epoch {epoch}/{total}  {shown}  {1 / seconds_per_epoch:.2f} "
                    f"epochs/s  ETA {_format_duration((total - epoch) * seconds_per_epoch)}",
                    status=shown,
                )
        _print(
            f"[{stage}] finished {done_here} epochs in {_format_duration(time.time() - started)}"
            if done_here
            else f"[{stage}] complete ({epoch}/{total} epochs); logging its end, which an "
            f"interrupted or failed run left undone",
            flush=True,
        )
        # The exported policies, to the host on process 0: each seed's GIF rollout runs there alone.
        policy_params = jax.device_get(state.policy_params) if write else None
        simulate = _stage_rollout(learner, world) if write else None
        for i, (s, d, csv_path, history, writer) in enumerate(
            zip(index, dirs, csv_paths, histories, writers)
        ):
            if not done_here and d not in unlogged:  # a seed whose end was logged already
                continue
            _log_stage_end(
                writer,
                seed_configs[i],
                stage,
                simulate,
                _seed_slice(policy_params, s),
                world,
                csv_path,
                d,
                history,
            )
        return state.policy_params
    finally:
        workdirs.resumes_at("")
        for writer in writers:
            writer.close()


def _seed_config(config, seed: int) -> ml_collections.ConfigDict:
    """The one-seed config of seed `seed` of a config with several."""
    config = config.copy_and_resolve_references()
    config.update(seed=seed, num_seeds=1)
    return config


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
                _print(f"removed {path}, left by a run that was killed", flush=True)
        dirs = checkpoints.seed_workdirs(workdir, config)
        if devices.is_writer():
            checkpoints.write_config(workdir, config)
        if devices.is_writer() and seeds > 1:  # each seed's workdir: a one-seed workdir
            for i, d in enumerate(dirs):
                checkpoints.write_config(d, _seed_config(config, params.run.seed + i))
        _print(
            f"training {', '.join(names)} in {workdir}: N={world.n_agents} "
            f"density={world.density} w={world.width:.2f} T={world.horizon} "
            f"on {devices.count()} {jax.devices()[0].platform} device(s)"
            + (f", seeds {params.run.seed}..{params.run.seed + seeds - 1}" if seeds > 1 else ""),
            flush=True,
        )
        estimate = Estimate({stage: params.blocks[stage].epochs for stage in names})
        for stage in names:
            upstream, actor_params = stages.REGISTRY[stage].starts_from, None
            if upstream is not None:
                loaded = [trained.load_actor_params(d, upstream) for d in dirs]
                actor_params = [p for _, p, _ in loaded]
                actor_params = actor_params[0] if seeds == 1 else _stack(actor_params)
                upstream = {"stage": upstream, "epoch": loaded[0][2]["epoch"]}
            run_stage(params, config, stage, workdir, actor_params, upstream, estimate)
    sys.stdout.flush()

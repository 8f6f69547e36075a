"""The training loop that owns a workdir: stages (IL, then RL), compiled chunks of epochs,
checkpoints, resume, progress, CSV and TensorBoard logs, the Fig. 2 curves.

Python only runs between chunks: each chunk of `epochs_per_chunk` epochs is one compiled
call; after it the metrics are logged and the stage's whole state is checkpointed, so a
killed run started again with the same workdir resumes at the last chunk boundary and ends
with the same numbers as an uninterrupted run.
"""

from __future__ import annotations

import csv
import os
import sys
import time

import jax
import ml_collections
import numpy as np

from umpjax import checkpoints, gnn, plots
from umpjax.tensorboard import SummaryWriter
from umpjax.world import WorldParams, graphs_tuple, reset, sense


def world_from_config(config) -> WorldParams:
    return WorldParams.from_config(config.world)


def stages_of(config) -> list[str]:
    stages = [s.strip() for s in str(config.stages).split(",") if s.strip()]
    for stage in stages:
        if stage not in checkpoints.STAGES:
            raise ValueError(f"stages={config.stages!r}: unknown stage {stage!r}; allowed: "
                             f"{', '.join(checkpoints.STAGES)} (comma-separated, in order)")
    if not stages:
        raise ValueError(f"stages={config.stages!r}: name at least one of "
                         f"{', '.join(checkpoints.STAGES)}")
    return stages


def make_stage(config, stage: str, world: WorldParams, init_actor_params=None):
    """(learner, init_fn(key), total epochs) of a stage; the fine-tuning stages start from
    `init_actor_params`."""
    if stage == "il":
        from umpjax.imitation import make_imitation

        learner = make_imitation(config, world)
        return learner, learner.init, config.il.epochs
    if stage == "apg":
        from umpjax.apg import make_apg

        learner, epochs = make_apg(config, world), config.apg.epochs
    else:
        from umpjax.td3 import make_td3

        learner, epochs = make_td3(config, world), config.rl.epochs
    return learner, lambda key: learner.init(key, init_actor_params), epochs


def abstract_stage_state(config, stage: str):
    """(actor module, abstract learner state) of a stage, for restoring its checkpoint."""
    world = world_from_config(config)
    il_learner, il_init, _ = make_stage(config, "il", world)
    key = jax.random.PRNGKey(0)
    if stage == "il":
        return il_learner.actor, jax.eval_shape(il_init, key)
    actor_params = jax.eval_shape(il_init, key).actor_params
    learner, _, _ = make_stage(config, stage, world)
    return learner.actor, jax.eval_shape(learner.init, key, actor_params)


def abstract_actor_params(config):
    """(actor module, abstract params) of the network `config` describes."""
    world = world_from_config(config)
    actor = gnn.actor_from_config(config.network, world.max_speed)
    state = reset(jax.random.PRNGKey(0), world)
    sensing = sense(state, world)
    graph = graphs_tuple(sensing.observation, sensing.neighbors)
    return actor, jax.eval_shape(actor.init, jax.random.PRNGKey(0), graph)


def stage_key(seed: int, stage: str) -> jax.Array:
    """The PRNG key a stage starts from: the seed folded with the stage's index in
    `checkpoints.STAGES`, so every stage draws its own numbers."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), checkpoints.STAGES.index(stage))


def _format_duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m" if seconds >= 3600 else \
        f"{seconds // 60}m{seconds % 60:02d}s"


def _write_csv(path: str, history: list[dict]) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(history[0]))
        writer.writeheader()
        writer.writerows(history)
    os.replace(tmp, path)


def _progress(stage, epoch, total, row, rate, eta):
    shown = "  ".join(f"{name} {row[name]:.4g}" for name in
                      ("loss", "critic_loss", "actor_loss", "bc_loss", "q", "reward", "cost",
                       "discounted_coverage", "collisions") if name in row)
    print(f"[{stage}] epoch {epoch}/{total}  {shown}  {rate:.2f} epochs/s  ETA "
          f"{_format_duration(eta)}", flush=True)


def run_stage(config, stage: str, workdir: str, world: WorldParams, init_actor_params=None):
    """Trains one stage to its last epoch, resuming from its latest checkpoint. Returns the
    params of the policy it exports."""
    learner, init, total = make_stage(config, stage, world, init_actor_params)
    state = init(stage_key(config.seed, stage))
    mngr = checkpoints.manager(workdir, stage)
    history: list[dict] = []
    if mngr.latest_step() is not None:
        state, record = checkpoints.restore(mngr, state)
        history = record["history"]
        print(f"[{stage}] resumed from epoch {record['epoch']} in {workdir}", flush=True)
    epoch = int(state.epoch)
    if epoch >= total:
        print(f"[{stage}] already complete ({epoch}/{total} epochs)", flush=True)
        return state.policy_params

    logdir = os.path.join(workdir, "logs")
    os.makedirs(logdir, exist_ok=True)
    writer = SummaryWriter(os.path.join(logdir, stage))
    csv_path = os.path.join(logdir, f"{stage}.csv")
    chunk = max(1, int(config.epochs_per_chunk))
    started, done_here = time.time(), 0
    while epoch < total:
        epochs = min(chunk, total - epoch)
        state, metrics = learner.train_chunk(state, epochs)
        metrics = jax.device_get(metrics)
        for i in range(epochs):
            row = {"epoch": epoch + i + 1}
            row.update({name: float(np.asarray(v)[i]) for name, v in sorted(metrics.items())})
            history.append(row)
            writer.scalars(row["epoch"], {f"{stage}/{k}": v for k, v in row.items()
                                          if k != "epoch"})
        epoch += epochs
        done_here += epochs
        checkpoints.save(mngr, epoch, state, {"epoch": epoch, "history": history})
        _write_csv(csv_path, history)
        rate = done_here / (time.time() - started)
        _progress(stage, epoch, total, history[-1], rate, (total - epoch) / rate)
    writer.close()
    print(f"[{stage}] finished {done_here} epochs in {_format_duration(time.time() - started)}",
          flush=True)
    plots.plot_training_curves(csv_path, os.path.join(workdir, f"training_{stage}.png"))
    return state.policy_params


def train_and_evaluate(config: ml_collections.ConfigDict, workdir: str) -> None:
    """Runs every stage of `config.stages` in order in one workdir (resumable anywhere)."""
    stages = stages_of(config)
    world = world_from_config(config)
    os.makedirs(workdir, exist_ok=True)
    checkpoints.write_config(workdir, config)
    print(f"training {', '.join(stages)} in {workdir}: N={world.n_agents} "
          f"density={world.density} w={world.width:.2f} T={world.horizon} "
          f"on {jax.devices()[0].platform}", flush=True)
    actor_params = None
    for stage in stages:
        if stage != "il" and actor_params is None:
            _, actor_params, _ = checkpoints.load_actor_params(workdir, "il")
        actor_params = run_stage(config, stage, workdir, world, actor_params)
    sys.stdout.flush()

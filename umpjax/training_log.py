"""The one writer of a training run (as Brax's `progress_fn` or clu's metric writers):
`training.run_stage` hands it every chunk's rows and its end, and it writes each seed's
CSV log (`logs/<stage>.csv`), TensorBoard (scalars, the config, and at the end the Fig. 2
curves, a GIF of one rollout and the hparams; tensorboardX), the progress bar and the
ETA. Process 0 writes; on the other processes of a multi-process run it writes nothing.
"""

from __future__ import annotations

import contextlib
import csv
import io
import os
import time

import jax
import ml_collections
import numpy as np
from PIL import Image
from tensorboardX import SummaryWriter
from tensorboardX.proto.summary_pb2 import Summary

from umpjax.learning import stages
from umpjax.policies import policies, rollout
from umpjax.reporting import charts, gifs, training_curves
from umpjax.runtime import devices, progress
from umpjax.seed_stack import Seeds, slice_seed
from umpjax.sim.world import WorldParams
from umpjax.storage import workdirs

# The held-out numbers a stage's hparams entry reports (TensorBoard's HPARAMS tab).
HPARAM_METRICS = ("discounted_coverage", "collisions")
# Where a run's estimate on a CPU exceeds this, it names the variants that reproduce the
# paper's rows on one (configs/il_rl.py's `td3` and `wide`; their runs in
# docs/experiments.md).
CPU_LONG_SECONDS = 2 * 3600
CPU_VARIANT = (
    "configs/il_rl.py:td3 is this pipeline on one core: IL then the paper's TD3 with an "
    "n-step target, through the safety shield (TD3 41 min from the IL: 0.784 at seeds "
    "0 and 1 with no collision; the paper's RL row is 0.76 / 0.02); :wide reaches the "
    "paper's IL and RL rows fine-tuning with APG (IL 38 min + APG 39 min), and :fast "
    "above them in 13 min on two cores (docs/experiments.md#td3-the-papers-schedule, "
    "#time-to-a-policy)"
)
# The metrics of an epoch that the progress shows, those a stage logs, in this order.
_SHOWN = (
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


def say(*args, **kwargs) -> None:
    """`print` on process 0 only: every process of a multi-process run runs the loop."""
    if devices.is_writer():
        print(*args, **kwargs)


def format_duration(seconds: float) -> str:
    """'1h02m' from an hour on, else '3m04s'."""
    seconds = int(round(seconds))
    return (
        f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"
        if seconds >= 3600
        else f"{seconds // 60}m{seconds % 60:02d}s"
    )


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
        run = f"the run {format_duration(left)}"
        if later:
            untimed = ", ".join(f"{name}'s {self.epochs[name]} epochs" for name in later)
            run = f"the run at least {format_duration(left)} ({untimed} not timed yet)"
        lines = [
            f"[{stage}] {seconds_per_epoch:.3g} s an epoch: ETA {stage} "
            f"{format_duration(left)}, {run}"
        ]
        if platform == "cpu" and left > CPU_LONG_SECONDS and not self.warned:
            self.warned = True
            lines.append(f"[{stage}] more than 2 hours on this CPU: {CPU_VARIANT}")
        return lines


def seed_config(config, seed: int) -> ml_collections.ConfigDict:
    """The one-seed config of seed `seed` of a config with several."""
    config = config.copy_and_resolve_references()
    config.update(seed=seed, num_seeds=1)
    return config


def _write_csv(path: str, history: list[dict]) -> None:
    with workdirs.atomic_write(path, newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(history[0]))
        writer.writeheader()
        writer.writerows(history)


def _metrics_line(row) -> str:
    """The metrics of an epoch that the progress shows."""
    return "  ".join(f"{name} {row[name]:.4g}" for name in _SHOWN if name in row)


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
    `StageLog.finish`, compiled once for every seed of a stage."""
    return jax.jit(
        lambda params, key: rollout.rollout(
            policies.actor_policy(learner.actor, params), key, world, record_positions=True
        )
    )


def stage_logged(workdir: str, stage: str) -> bool:
    """Whether the end of `stage` was logged in `workdir` (`StageLog.finish` ran to its
    end: `training_<stage>.png`, written last)."""
    return os.path.exists(os.path.join(workdir, f"training_{stage}.png"))


class TrainingLog:
    """The writer of a whole run, one `stage` log after the other.

    config: the ConfigDict the run trains with, which TensorBoard records (its text and
    hparams); eval_seed: the key of the GIF's rollout (`run.eval_seed`); estimate: what the
    run will cost (`Estimate`; by default one of each stage alone), said after each
    stage's first chunk."""

    def __init__(self, config, eval_seed: int, estimate: Estimate | None = None):
        self.config, self.eval_seed, self.estimate = config, eval_seed, estimate

    def stage(self, stage: str, seeds: Seeds, total: int, histories: list) -> StageLog:
        """The log of `stage`'s `total` epochs over `seeds`; writes again the CSV rows of
        the restored `histories` (a run killed between a checkpoint and its CSV row loses
        no row)."""
        return StageLog(self, stage, seeds, total, histories)


class StageLog:
    """The log of one stage (`TrainingLog.stage`): each seed's CSV and TensorBoard stream
    (scalars, the config it trained with: that seed's config.json, and at the end its
    curves, GIF and hparams), and the progress of their mean."""

    def __init__(self, run: TrainingLog, stage: str, seeds: Seeds, total: int, histories):
        self.run, self.stage, self.seeds, self.total = run, stage, seeds, total
        self.write = devices.is_writer()  # logs and curves: process 0 only
        self.csv_paths = [os.path.join(d, "logs", f"{stage}.csv") for d in seeds.dirs]
        for path, history in zip(self.csv_paths, histories):
            if self.write:
                os.makedirs(os.path.dirname(path), exist_ok=True)
            if self.write and history:
                _write_csv(path, history)
        # A stage interrupted (or failed) in its final logging is complete but not logged:
        # the logging runs again (process 0's).
        self.unlogged = [d for d in seeds.dirs if not stage_logged(d, stage)] if self.write else []
        self.label = stage if seeds.count == 1 else f"{stage} mean of {seeds.count} seeds"
        config = run.config
        self.configs = (
            [config] if seeds.count == 1 else [seed_config(config, s) for s in seeds.numbers]
        )
        self.writers, self.bar = [], None
        self.started, self.compiling, self.done_here = time.time(), 0.0, 0

    def write_rows(self, i: int, history: list[dict]) -> None:
        """The CSV of the `i`-th seed of `seeds`: every row of its `history` (at each
        checkpoint)."""
        if self.write:
            _write_csv(self.csv_paths[i], history)

    @contextlib.contextmanager
    def running(self, epoch: int):
        """Each seed's TensorBoard writer from `epoch` on, with the config it trains with,
        closed when the block ends."""
        if self.write:
            self.writers = [
                SummaryWriter(os.path.join(d, "logs", self.stage)) for d in self.seeds.dirs
            ]
        try:
            for writer, config in zip(self.writers, self.configs):
                writer.add_text(
                    "config", "```\n" + config.to_json_best_effort(indent=2) + "\n```", epoch
                )
            yield
        finally:
            for writer in self.writers:
                writer.close()

    @contextlib.contextmanager
    def progress_bar(self, epoch: int):
        """The progress bar of the epochs from `epoch` on, and the clock of their rate."""
        self.started = time.time()
        enabled = self.write and epoch < self.total
        with progress.Bar(f"[{self.label}]", self.total, epoch, "epochs", enabled=enabled) as bar:
            self.bar = bar
            yield

    def compiled(self, seconds: float) -> None:
        """`seconds` spent compiling, which the epochs' rate leaves out."""
        self.compiling += seconds

    def chunk(self, epoch: int, epochs: int, histories: list) -> None:
        """The chunk of `epochs` that ended at `epoch`, checkpointed: each seed's rows (the
        last `epochs` of its history) as TensorBoard scalars, the estimate after the
        stage's first chunk, and the progress of the seeds' mean."""
        for history, writer in zip(histories, self.writers):
            for row in history[-epochs:]:
                for name, value in row.items():
                    if name != "epoch":
                        writer.add_scalar(f"{self.stage}/{name}", value, row["epoch"])
        for writer in self.writers:
            writer.flush()
        seconds = max(time.time() - self.started - self.compiling, 1e-6)
        seconds_per_epoch = seconds / (self.done_here + epochs)
        if not self.done_here:
            platform = jax.devices()[0].platform
            estimate = self.run.estimate or Estimate({self.stage: self.total})
            for line in estimate.lines(self.stage, seconds_per_epoch, epoch, platform):
                say(line, flush=True)
        self.done_here += epochs
        mean = {k: float(np.mean([h[-1][k] for h in histories])) for k in histories[0][-1]}
        shown = _metrics_line(mean)
        self.bar.update(
            epoch,
            f"[{self.label}] epoch {epoch}/{self.total}  {shown}  {1 / seconds_per_epoch:.2f} "
            f"epochs/s  ETA {format_duration((self.total - epoch) * seconds_per_epoch)}",
            status=shown,
        )

    def finish(self, learner, world: WorldParams, epoch: int, policy_params, histories) -> None:
        """The stage's end at `epoch`: how long it took, and each seed's curves, GIF and
        hparams (`_log_end`; a seed whose end was logged already is skipped when this run
        trained no epoch)."""
        say(
            f"[{self.stage}] finished {self.done_here} epochs in "
            f"{format_duration(time.time() - self.started)}"
            if self.done_here
            else f"[{self.stage}] complete ({epoch}/{self.total} epochs); logging its end, "
            f"which an interrupted or failed run left undone",
            flush=True,
        )
        # The exported policies, to the host on process 0: each seed's GIF rollout runs there alone.
        policy_params = jax.device_get(policy_params) if self.write else None
        simulate = _stage_rollout(learner, world) if self.write else None
        for i, (s, d, csv_path, history, writer) in enumerate(
            zip(self.seeds.index, self.seeds.dirs, self.csv_paths, histories, self.writers)
        ):
            if not self.done_here and d not in self.unlogged:  # its end was logged already
                continue
            self._log_end(
                writer,
                self.configs[i],
                simulate,
                slice_seed(policy_params, s),
                world,
                csv_path,
                d,
                history,
            )

    def _log_end(
        self, writer, config, simulate, policy_params, world, csv_path, workdir, history
    ) -> None:
        """What a finished stage adds to a seed's TensorBoard: the Fig. 2 curves (also
        written as `training_<stage>.png`), a GIF of one rollout of the exported policy
        (also written beside the events), and the stage's hparams with its final held-out
        numbers.

        `simulate` is `_stage_rollout`'s; `policy_params` are on the host (one seed's): the
        rollout runs on this process's default device alone, so process 0 logs without
        the other processes. Each file is written atomically, and `training_<stage>.png`
        last: it marks the stage's logging done (`stage_logged`), so a run interrupted
        here writes it all again when resumed."""
        stage, epoch = self.stage, history[-1]["epoch"]
        figure = training_curves.training_curves_figure(csv_path)
        writer.add_figure("training_curves", figure, epoch, close=False)
        key = jax.random.PRNGKey(self.run.eval_seed)
        trajectory = jax.device_get(simulate(policy_params, key))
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
            {f"hparams/{n}": history[-1][n] for n in HPARAM_METRICS if n in history[-1]},
            name="hparams",
            global_step=epoch,
        )
        writer.flush()
        charts.save_figure(figure, os.path.join(workdir, f"training_{stage}.png"))

"""A stage's checkpoints over its seeds (`seed_stack.Seeds`): resuming at the newest epoch
every seed reached, and saving every seed's state with its history and CSV rows as one
uninterrupted step, the newest checkpoint, where an interrupted run resumes. Each
checkpoint records the upstream checkpoint the stage started from, and a resumed stage
refuses another; and the stage's wall time to it, which the exported policy's record
keeps (`benchmarks/bench_time_to_policy.py` reads it there)."""

from __future__ import annotations

import time
from collections.abc import Callable

from umpjax.seed_stack import Seeds, slice_seed
from umpjax.storage import checkpoints, workdirs


def _check_upstream(stage: str, workdir: str, recorded, upstream) -> None:
    if recorded is not None and upstream is not None and recorded != upstream:
        raise ValueError(
            f"{stage}: trained from {recorded['stage']} epoch {recorded['epoch']}, but "
            f"{upstream['stage']}'s checkpoint in {workdir} is now epoch "
            f"{upstream['epoch']}: the stages are out of step; train {stage} in a new "
            f"workdir"
        )


class StageCheckpoints:
    """The checkpoints of `stage` in each seed's workdir of `seeds`.

    upstream: {'stage', 'epoch'} of the checkpoint the stage's initial actor parameters
    come from, or None; workdir: the run's, named in the messages.

    Each checkpoint's record also holds `wall_seconds`, the stage's wall time from its
    start in this run (compile included) to this checkpoint, plus that of the runs it
    resumed from, each to its own last checkpoint (None when one of them did not record
    it, being older), and `runs`, how many runs trained it so far (1: uninterrupted)."""

    def __init__(self, stage: str, workdir: str, seeds: Seeds, upstream: dict | None):
        self.stage, self.workdir, self.seeds, self.upstream = stage, workdir, seeds, upstream
        self.mngrs = [checkpoints.manager(d, stage) for d in seeds.dirs]
        self.started = time.perf_counter()
        self.earlier_seconds, self.earlier_runs = 0.0, 0  # of the runs this one resumes

    def restore(self, likes: list, say: Callable[..., None]) -> tuple[list, list]:
        """(states, histories) of every seed at the newest epoch all of them reached (a run
        killed between two seeds' saves left one seed a chunk ahead); `likes` (the initial
        states) and empty histories when some seed has no checkpoint yet (the others'
        first steps are deleted and written again). `say` tells where it resumed."""
        mngrs, stage = self.mngrs, self.stage
        if any(mngr.latest_step() is None for mngr in mngrs):
            for mngr in mngrs:
                checkpoints.discard_after(mngr, 0)
            return likes, [[] for _ in mngrs]
        restored = [checkpoints.restore(mngr, like) for mngr, like in zip(mngrs, likes)]
        epoch = min(record["epoch"] for _, record in restored)
        restored = [
            (state, record) if record["epoch"] == epoch else checkpoints.restore(mngr, like, epoch)
            for (state, record), mngr, like in zip(restored, mngrs, likes)
        ]
        for mngr, (_, record) in zip(mngrs, restored):
            checkpoints.discard_after(mngr, epoch)
            _check_upstream(stage, self.workdir, record.get("upstream"), self.upstream)
        first = restored[0][1]  # the seeds train together: one clock
        self.earlier_seconds, self.earlier_runs = first.get("wall_seconds"), first.get("runs", 1)
        say(f"[{stage}] resumed from epoch {epoch} in {self.workdir}", flush=True)
        return [state for state, _ in restored], [record["history"] for _, record in restored]

    def save(self, epoch: int, state, histories: list, write_rows: Callable) -> None:
        """Every seed's checkpoint step `epoch` (its slice of the stacked `state` and its
        history) and CSV rows (`write_rows(seed number, history)`), uninterrupted."""
        earlier = self.earlier_seconds
        seconds = None if earlier is None else earlier + time.perf_counter() - self.started
        with workdirs.uninterrupted():
            for i, (s, mngr, history) in enumerate(zip(self.seeds.index, self.mngrs, histories)):
                checkpoints.save(
                    mngr,
                    epoch,
                    slice_seed(state, s),
                    {
                        "epoch": epoch,
                        "history": history,
                        "upstream": self.upstream,
                        "wall_seconds": seconds,
                        "runs": self.earlier_runs + 1,
                    },
                )
                write_rows(i, history)
            workdirs.resumes_at(f"{self.stage} epoch {epoch}")

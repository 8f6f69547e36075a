"""Progress of training and evaluation: a live `rich` bar (done / total, rate, ETA) when
stdout is a terminal, one plain line per update otherwise (CI, logs, pipes).

While the bar is live, rich redirects stdout above it, so `print` (and the evaluation's
`log`) keeps writing lines that stay on the screen. Until the first update the bar says
`compiling …`: the first epoch or cell of a process compiles (or loads from the compile
cache) before it runs, which takes seconds to minutes with nothing else to show.
"""

from __future__ import annotations

import sys

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

# The bar's status until the first update.
COMPILING = "compiling …"
# The rate and ETA average over the whole run (rich's default of 30 s would forget a
# training chunk of a minute and show no rate at all).
_SPEED_PERIOD_SECONDS = 7 * 24 * 3600.0


class _Rate(ProgressColumn):
    def __init__(self, unit: str):
        super().__init__()
        self.unit = unit

    def render(self, task) -> Text:
        return Text("" if task.speed is None else f"{task.speed:.2f} {self.unit}/s")


class Bar:
    """`with Bar("[il]", total, completed, "epochs") as bar: bar.update(done, line, status)`.

    On a terminal, a bar of `completed` out of `total` with the rate and ETA, and `status`
    beside it (`COMPILING` until the first update); elsewhere, `update` prints `line` (if
    any) and nothing else. With `enabled=False` (the processes but 0 of a multi-process
    run), nothing at all.
    """

    def __init__(
        self,
        description: str,
        total: int,
        completed: int = 0,
        unit: str = "epochs",
        enabled: bool = True,
    ):
        self._enabled = enabled
        self._progress = None
        if enabled and sys.stdout.isatty():
            self._progress = Progress(
                TextColumn("{task.description}", markup=False),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn(unit),
                _Rate(unit),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[status]}", markup=False),
                speed_estimate_period=_SPEED_PERIOD_SECONDS,
            )
            self._task = self._progress.add_task(
                description, total=total, completed=completed, status=COMPILING
            )

    @property
    def live(self) -> bool:
        return self._progress is not None

    def __enter__(self) -> Bar:
        if self.live:
            self._progress.start()
        return self

    def __exit__(self, *exc) -> None:
        if self.live:
            self._progress.stop()

    def update(self, completed: int, line: str | None = None, status: str = "") -> None:
        if self.live:
            self._progress.update(self._task, completed=completed, status=status)
        elif self._enabled and line is not None:
            print(line, flush=True)

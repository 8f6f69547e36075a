"""The axes of an evaluation grid: which world fields vary from cell to cell (`AXES`), the
cell of a results.json row (`row_key`) and the policies and cells that the tables and
figures lay out (`Grid`). Evaluation's settings, its rows and every table and figure
read them from here."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence


@dataclasses.dataclass(frozen=True)
class Grid:
    """The policies, team sizes N, densities ρ, scenarios and communication intervals that
    the tables and figures lay out. The (N, ρ) tables and figures are of the first
    scenario and interval; the scenario table and the delay plot are at the (N, ρ) of
    Fig. 3 (N = 100, ρ = 1 or the closest)."""

    policies: tuple[str, ...]
    n_agents: tuple[int, ...]
    densities: tuple[float, ...]
    scenarios: tuple[str, ...] = ("uniform",)
    comm_intervals: tuple[float, ...] = (0.0,)

    @property
    def is_grid(self) -> bool:
        return len(self.n_agents) > 1 or len(self.densities) > 1

    @property
    def cells(self) -> list[tuple[int, float, str, float]]:
        """(N, ρ, scenario, comm_interval) of every cell, in the order they run."""
        return [
            (n, d, s, c)
            for s in self.scenarios
            for c in self.comm_intervals
            for n in self.n_agents
            for d in self.densities
        ]

    def key(self, name: str, n: int, density: float, scenario=None, comm_interval=None):
        """The row_key of a cell; scenario and interval default to the first of the grid."""
        return (
            name,
            n,
            density,
            self.scenarios[0] if scenario is None else scenario,
            self.comm_intervals[0] if comm_interval is None else comm_interval,
        )

    @property
    def center(self) -> tuple[int, float]:
        """(N, ρ) of Fig. 3: N = 100, ρ = 1, or the closest the grid has."""
        return closest(self.n_agents, 100), closest(self.densities, 1.0)


# The grid's axes (those of `Grid.cells` and `row_key`, in their order): the world's fields
# of which every combination is one cell (its other fields are one value), each with its
# value in the rows written before it was an axis (None: an axis from the first version).
AXES = {"n_agents": None, "density": None, "scenario": "uniform", "comm_interval": 0.0}
# The axes added later, and that value.
AXIS_DEFAULTS = {axis: old for axis, old in AXES.items() if old is not None}


def row_value(row: dict, axis: str):
    """The row's value of a grid axis (`AXIS_DEFAULTS` for rows that predate it)."""
    return row.get(axis, AXIS_DEFAULTS.get(axis))


def row_key(row: dict) -> tuple:
    """(policy, N, ρ, scenario, comm_interval): the cell of a results.json row."""
    return (
        row["policy"],
        row["n_agents"],
        row["density"],
        row_value(row, "scenario"),
        row_value(row, "comm_interval"),
    )


def lookup(rows: Sequence[dict], key: tuple) -> dict:
    """The row of `rows` whose `row_key` is `key`; KeyError if none."""
    for row in rows:
        if row_key(row) == key:
            return row
    raise KeyError(key)


def closest(values: Sequence[float], target: float) -> float:
    """The value of `values` nearest `target` on a log scale."""
    return min(values, key=lambda v: abs(math.log(v / target)))

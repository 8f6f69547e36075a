"""The names of the policies that evaluate.py and the report run: one registry.

A name is a baseline or a learned policy. A baseline is registered where it is defined
(`register_baseline`; `umpjax.policies.policies` registers `lsap`, `capt`, `hop0` and the
family `hopD` for D >= 1, docs/design.md §6). A learned policy is registered with its
training stage (`umpjax.learning.stages.register`): `gnn_<stage>` loads that stage of a
checkpoint, `gnn` the latest trained one. Everything else (the allowed list of the one-line
error, the checkpoint stage of a name, the paper's labels, which policies take a
communication delay) is read from here.

Earlier versions called the TD3 stage `rl`: its config block, its `stages` entry, its
checkpoint folders and its policy `gnn_rl`. `RENAMED` is the one alias through which
their workdirs, exports and results files are read (`current`).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any, NamedTuple


class Baseline(NamedTuple):
    make: Callable[[Any], Any]  # (WorldParams) -> Policy
    label: str | None = None  # the paper's label (Table I); None: the paper has none
    # Needs no messages, so it takes any comm_interval; a baseline that exchanges them
    # (and does not model a delay) is refused at comm_interval > 0.
    delay_free: bool = False


class Family(NamedTuple):
    pattern: str  # a name of the family, with one group: its integer ('hop([1-9][0-9]*)')
    allowed: str  # how the one-line error lists it ('hopD (D >= 1, e.g. hop1)')
    member: Callable[[int], Baseline]  # (the integer) -> the baseline


BASELINES: dict[str, Baseline] = {}
FAMILIES: list[Family] = []
# Learned policy name -> its checkpoint stage (None: the latest trained one), and each
# stage's label in pipeline order, filled by `umpjax.learning.stages.register`.
LEARNED: dict[str, str | None] = {"gnn": None}
STAGE_LABELS: dict[str, str] = {}
# A stage's name in workdirs and results files of earlier versions -> its name.
RENAMED = {"rl": "td3"}


def current(name: str) -> str:
    """A stage's or a learned policy's name as this version calls it ('rl' -> 'td3',
    'gnn_rl' -> 'gnn_td3'); any other name unchanged."""
    prefix = "gnn_" if name.startswith("gnn_") else ""
    stage = name.removeprefix(prefix)
    return prefix + RENAMED.get(stage, stage)


def register_baseline(name: str, baseline: Baseline) -> Baseline:
    if name in BASELINES or name in LEARNED:
        raise ValueError(f"policy {name!r}: registered already")
    BASELINES[name] = baseline
    return baseline


def register_family(family: Family) -> Family:
    FAMILIES.append(family)
    return family


def register_learned(stage: str, label: str) -> str:
    """Registers `gnn_<stage>`, the learned policy of checkpoint stage `stage`; returns it."""
    name = f"gnn_{stage}"
    if name in BASELINES or name in LEARNED:
        raise ValueError(f"policy {name!r}: registered already")
    LEARNED[name], STAGE_LABELS[stage] = stage, label
    return name


def baseline(name: str) -> Baseline | None:
    """The baseline called `name`, or None for any other name."""
    if name in BASELINES:
        return BASELINES[name]
    for family in FAMILIES:
        match = re.fullmatch(family.pattern, name)
        if match:
            return family.member(int(match.group(1)))
    return None


def is_baseline(name: str) -> bool:
    return baseline(name) is not None


def is_learned(name: str) -> bool:
    return name in LEARNED


def stages() -> list[str]:
    """The registered training stages, in pipeline order (what a workdir may hold)."""
    return list(STAGE_LABELS)


def baselines_allowed() -> str:
    return ", ".join([*BASELINES, *(family.allowed for family in FAMILIES)])


def unknown(name: str) -> str:
    """The error text for a name that is neither a baseline nor a learned policy."""
    return f"unknown policy {name!r}; allowed: {baselines_allowed()}, {', '.join(LEARNED)}"


def learned_name(stage: str) -> str:
    """The name of the learned policy of checkpoint stage `stage` ('td3' -> 'gnn_td3')."""
    name = f"gnn_{stage}"
    if LEARNED.get(name) != stage:
        raise ValueError(
            f"stage={stage!r}: no learned policy of that stage; allowed: "
            f"{', '.join(s for s in LEARNED.values() if s)}"
        )
    return name


def paper_label(name: str, stage: str | None = None) -> str | None:
    """The paper's label of a policy ('LSAP', '1-Hop', 'GNN (TD3)'), or None.

    stage: the checkpoint stage a learned policy loaded (it names `gnn` too).
    """
    if is_learned(name):
        return STAGE_LABELS.get(stage or LEARNED[name])
    found = baseline(name)
    return found.label if found else None

"""The names of the policies that evaluate.py and the report run, in one place.

A name is a baseline (`lsap`, `capt`, `hop0`, `hopD` for D >= 1, docs/design.md §6) or a
learned policy (`gnn` loads the latest trained stage of a checkpoint, `gnn_<stage>` that
stage's). This module parses names, words the one-line error for an unknown one, maps a
learned name to its checkpoint stage and back, and gives the paper's label of each
(`GNN (RL)`, `1-Hop`, ...). It imports nothing heavy: `policies.baseline` builds the
baselines, `evaluation` loads the learned ones.
"""

from __future__ import annotations

import re

# learned policy name -> its checkpoint stage (None: the latest trained one)
LEARNED = {"gnn": None, "gnn_il": "il", "gnn_rl": "rl", "gnn_apg": "apg"}
BASELINES_ALLOWED = "lsap, capt, hop0, hopD (D >= 1, e.g. hop1)"
ALLOWED = f"{BASELINES_ALLOWED}, {', '.join(LEARNED)}"
# The paper's labels of the baselines it reports (Table I).
_BASELINE_LABELS = {"lsap": "LSAP", "capt": "CAPT", "hop0": "0-Hop", "hop1": "1-Hop"}


def hops(name: str) -> int | None:
    """D of a d-hop name ('hop0' -> 0, 'hop12' -> 12), None for any other name."""
    if name == "hop0":
        return 0
    match = re.fullmatch(r"hop([1-9][0-9]*)", name)
    return int(match.group(1)) if match else None


def is_baseline(name: str) -> bool:
    return name in ("lsap", "capt") or hops(name) is not None


def is_learned(name: str) -> bool:
    return name in LEARNED


def unknown(name: str) -> str:
    """The error text for a name that is neither a baseline nor a learned policy."""
    return f"unknown policy {name!r}; allowed: {ALLOWED}"


def learned_name(stage: str) -> str:
    """The name of the learned policy of checkpoint stage `stage` ('rl' -> 'gnn_rl')."""
    name = f"gnn_{stage}"
    if LEARNED.get(name) != stage:
        raise ValueError(
            f"stage={stage!r}: no learned policy of that stage; allowed: "
            f"{', '.join(s for s in LEARNED.values() if s)}"
        )
    return name


def paper_label(name: str, stage: str | None = None) -> str | None:
    """The paper's label of a policy ('LSAP', '1-Hop', 'GNN (RL)'), or None.

    stage: the checkpoint stage a learned policy loaded (it names `gnn` too).
    """
    if is_learned(name):
        stage = stage or LEARNED[name]
        return f"GNN ({stage.upper()})" if stage else None
    return _BASELINE_LABELS.get(name)

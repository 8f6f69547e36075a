"""The shipped policies: `umpjax.storage.pretrained.path("cpu")` is the directory of the policy
that `configs/il_rl.py:cpu` trains (stages il and apg), usable wherever a training workdir
is (`evaluate.py --config.checkpoint=...`, `trained.load_policy`, `make paper WORKDIR=...`).

In a checkout (or an editable install) that is `pretrained/<name>` of the repository; a
wheel installs the same folders as the package data of `umpjax._shipped`.
"""

from __future__ import annotations

import contextlib
import os

_PACKAGE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # umpjax/
# A wheel's package data first, then the checkout's folder.
_ROOTS = (os.path.join(_PACKAGE, "_shipped"), os.path.join(os.path.dirname(_PACKAGE), "pretrained"))


def _root() -> str:
    for root in _ROOTS:
        if os.path.isdir(root):
            return root
    raise FileNotFoundError(f"no shipped policies: none of {', '.join(_ROOTS)} exists")


def names() -> list[str]:
    """The shipped policies' names, sorted ('cpu', ...)."""
    root = _root()
    return sorted(
        name for name in os.listdir(root) if os.path.isfile(os.path.join(root, name, "config.json"))
    )


def path(name: str = "cpu") -> str:
    """The directory of the shipped policy `name`; FileNotFoundError naming the ones there."""
    directory = os.path.join(_root(), name)
    if not os.path.isfile(os.path.join(directory, "config.json")):
        raise FileNotFoundError(
            f"pretrained={name!r}: no such shipped policy; shipped: {', '.join(names())}"
        )
    return directory


def resolve(workdir: str) -> str:
    """`workdir` if it is a directory, else the shipped policy of that name when there is
    one (`edge`: `--config.checkpoint=edge`), else `workdir` unchanged (the caller's check
    names it)."""
    if workdir and not os.path.isdir(workdir) and os.sep not in workdir:
        with contextlib.suppress(FileNotFoundError):
            return path(workdir)
    return workdir

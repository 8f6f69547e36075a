"""The shipped config files: `il.py`, `il_rl.py` (training) and `evaluate.py`, each a
`get_config(variant=None)`. A command's `--config=FILE[:VARIANT]` names a file; one that
does not exist but is a bare shipped name (`il_rl.py`) or a checkout's old
`configs/<name>` path resolves here (`resolve`), so the same command line works in a
checkout and from an installed wheel, from any directory.
"""

from __future__ import annotations

import os

DIRECTORY = os.path.dirname(os.path.abspath(__file__))


def names() -> list[str]:
    """The shipped config files, sorted ('evaluate.py', 'il.py', 'il_rl.py')."""
    return sorted(n for n in os.listdir(DIRECTORY) if n.endswith(".py") and n != "__init__.py")


def path(name: str) -> str:
    """The path of the shipped config file `name` ('il_rl.py')."""
    if name not in names():
        raise FileNotFoundError(
            f"config={name!r}: no such shipped config; shipped: {', '.join(names())}"
        )
    return os.path.join(DIRECTORY, name)


def resolve(file: str) -> str:
    """`file` if it exists; else the shipped config of its name when `file` is a bare name
    (`il_rl.py`) or lies in a folder named configs (`configs/il_rl.py`, the checkout's
    paths before the configs moved into the package); else `file` unchanged."""
    if os.path.isfile(file):
        return file
    folder, name = os.path.split(file)
    if name in names() and (not folder or os.path.basename(os.path.normpath(folder)) == "configs"):
        return os.path.join(DIRECTORY, name)
    return file

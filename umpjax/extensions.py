"""A user's own baselines, layouts, metrics and stages without a fork: `--import=MODULE`
(repeatable) on `train.py`, `evaluate.py` and `python -m umpjax.report` imports MODULE
before the config is read, so what it registers (`policy_names.register_baseline`,
`layouts.register_layout`, `metrics.register_metric`, `stages.register`; docs/api.md,
"Extend umpjax") is in that command's `--help`, its config checks, tables and figures.

MODULE is a module name, found on sys.path and in the current directory (`my_policies`,
`mypackage.layouts`), or the path of a `.py` file (`extensions/my_policies.py`).
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys

from absl import flags

FLAG = "import"
# The baselines each imported module registered (in the order of --import), for the
# report's Table I, which lists the package's own baselines by name.
IMPORTED_BASELINES: list[str] = []


def _values(argv) -> list[str]:
    """The values of every --import=VALUE (or --import VALUE) of `argv`, in order."""
    values = []
    for i, arg in enumerate(argv[1:], 1):
        if arg == "--":
            break
        name, sep, rest = arg.lstrip("-").partition("=")
        if arg.startswith("-") and name == FLAG:
            values.append(rest if sep else (argv[i + 1] if i + 1 < len(argv) else ""))
    return values


def import_module(value: str):
    """The module `value` names (a module name or a .py file), imported; ValueError in
    one line naming it if it is not found. An error inside the module propagates as is:
    its traceback is the user's to read."""
    if value.endswith(".py") or os.sep in value:
        if not os.path.isfile(value):
            raise ValueError(f"--import={value!r}: no such file; give a module name or a .py file")
        name = os.path.splitext(os.path.basename(value))[0]
        loaded = sys.modules.get(name)
        if loaded and os.path.abspath(getattr(loaded, "__file__", "")) == os.path.abspath(value):
            return loaded  # imported already (a second command in one process)
        spec = importlib.util.spec_from_file_location(name, value)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module
    if os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    try:
        return importlib.import_module(value)
    except ModuleNotFoundError as error:
        if error.name and value.startswith(error.name):  # the module itself, not its import
            raise ValueError(
                f"--import={value!r}: no module named {error.name!r} on sys.path or in "
                f"{os.getcwd()}; give a module name or a .py file"
            ) from None
        raise


def load(values) -> None:
    """Imports each module of `values` in order, recording the baselines it registers."""
    from umpjax.policies import policy_names

    for value in values:
        before = set(policy_names.BASELINES)
        import_module(value)
        IMPORTED_BASELINES.extend(n for n in policy_names.BASELINES if n not in before)


def define_and_load(argv=None) -> None:
    """Defines --import and imports its modules from the command line `argv` (sys.argv),
    before the command defines its config flag (whose default config reads the
    registries); a module that is not found exits with one line, status 1."""
    if FLAG not in flags.FLAGS:
        flags.DEFINE_multi_string(
            FLAG,
            [],
            "A module (name or .py file) to import first, repeatable: its registered "
            "baselines, layouts, metrics and stages are then known (docs/api.md, Extend umpjax).",
        )
    try:
        load(_values(sys.argv if argv is None else argv))
    except ValueError as error:
        sys.exit(f"error: {error}")

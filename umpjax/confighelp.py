"""`--help` of train.py and evaluate.py, generated from the typed params so that it cannot
drift: every field of a config with its default, what its check allows and its one line of
help, as its declaration says (`umpjax.runtime.config.field`); and the config files'
variants (their `VARIANTS`) with the fields they change.

The world's fields are checked by `WorldParams` itself (umpjax/sim/world.py), whose
fields are not declared with the kit: `world_fields` holds their help and allowed values.
"""

from __future__ import annotations

import dataclasses
import textwrap


def world_fields() -> dict[str, tuple[str, str]]:
    """The world's fields (docs/design.md §3), shared by training (`world.<field>`) and
    evaluation (`<field>`): name -> (help, allowed values as `WorldParams` checks them)."""
    from umpjax.sim.layouts import layouts_allowed

    return {
        "n_agents": ("robots N (and as many goals)", "an integer >= 2"),
        "density": (
            "robots per m²: the square's side is w = sqrt(N / density)",
            "a positive finite number at which the robots can be sampled",
        ),
        "radius": ("robot radius R (m); closer than 2R is a collision", "a positive finite number"),
        "min_separation": ("start and goal positions are at least this far apart (m)", ">= 0"),
        "dt": ("time step (s)", "a positive finite number"),
        "max_speed": (
            "largest speed u_max (m/s); actions are clipped to it",
            "a positive finite number",
        ),
        "horizon": ("steps T of an episode", "an integer between 1 and 100000"),
        "k": ("nearest robots and goals each robot senses and talks to", "an integer, 1 <= k < N"),
        "goal_sensing": (
            "the goals a robot observes: nearest, or free (the nearest no other robot holds)",
            "one of nearest, free (free: n_agents < 1000)",
        ),
        "coverage_radius": (
            "a goal is covered by a robot within this distance (m)",
            "a positive finite number",
        ),
        "gamma": ("discount of the discounted coverage (eq. 10)", "a number in (0, 1]"),
        "scenario": (
            "start layout of robots and goals (docs/design.md §3)",
            f"one of {layouts_allowed()}",
        ),
        "comm_interval": (
            "s between communication rounds; 0: every step (training: 0 only)",
            "0 (every step) or a positive multiple of dt",
        ),
    }


_EVALUATION_LISTS = ("policies", "n_agents", "density", "scenario", "comm_interval")
_ABSENT = object()  # a field the config file does not have


def _line(name: str, default, allowed: str, meaning: str) -> str:
    return "\n".join(
        [f"  {name} = {default!r}"]
        + textwrap.wrap(
            f"{meaning}; {allowed}", 100, initial_indent=" " * 6, subsequent_indent=" " * 6
        )
    )


def _declared(block: str, params: type) -> list[tuple[str, str, str]]:
    """(qualified name, allowed values, help) of each field a `Block` subclass declares."""
    return [
        (
            f"{block}.{f.name}" if block else f.name,
            f.metadata["check"].allowed,
            f.metadata["help"],
        )
        for f in dataclasses.fields(params)
    ]


def training_fields(config=None) -> list[tuple[str, object, str, str]]:
    """(qualified name, default, allowed values, help) of every field of a training config;
    the defaults are `config`'s (None: configs/il_rl.py's), the fields it lacks left out
    (the blocks of stages configs/il.py does not train)."""
    from umpjax.learning import hparams, stages
    from umpjax.policies.network_params import NetworkParams

    if config is None:
        from umpjax.configs import il_rl

        config = il_rl.get_config()
    defaults = _flat(config)
    rows = _declared("", hparams.RunParams)
    world = world_fields().items()
    rows += [(f"world.{name}", allowed, meaning) for name, (meaning, allowed) in world]
    rows += _declared("network", NetworkParams)
    for name, spec in stages.REGISTRY.items():
        rows += _declared(name, spec.params)
    return [
        (name, defaults[name], allowed, meaning)
        for name, allowed, meaning in rows
        if name in defaults
    ]


def evaluation_fields(config=None) -> list[tuple[str, object, str, str]]:
    """(name, default, allowed values, help) of every field of an evaluation config; the
    defaults are `config`'s (None: configs/evaluate.py's)."""
    from umpjax.evaluation import params

    declared = {name: (allowed, meaning) for name, (meaning, allowed) in world_fields().items()}
    declared |= {  # the evaluation's own: its axes are lists
        name: (allowed, meaning) for name, allowed, meaning in _declared("", params.EvalParams)
    }
    defaults = _flat(params.default_config() if config is None else config)
    return [
        (name, defaults[name], *declared[name])
        for name in params.default_config()
        if name in defaults
    ]


def _flat(config, prefix: str = "") -> dict:
    out = {}
    for name, value in config.items():
        if hasattr(value, "items"):
            out.update(_flat(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = value
    return out


def _variants(path: str, shown: str) -> list[str]:
    """'shown:variant  field=value, ...' of each variant the config file `path` declares
    (its `VARIANTS`, as configs/il_rl.py's), against the file's default; a config file that
    does not load is one line (`cli.ConfigFileError`)."""
    from umpjax import cli

    module = cli.load_config_module(path)
    base = _flat(cli.load_config_file(path))
    lines = [f"  {shown}  (its defaults)"]
    for variant in getattr(module, "VARIANTS", ()):
        changed = _flat(cli.load_config_file(f"{path}:{variant}"))
        diff = ", ".join(f"{k}={v!r}" for k, v in changed.items() if base.get(k) != v)
        lines += textwrap.wrap(
            f"{shown}:{variant}  {diff}", 100, initial_indent="  ", subsequent_indent="      "
        )
    return lines


def _document(title: str, usage: str, variants: list[str], fields, override: str) -> str:
    return "\n".join(
        [
            title,
            "",
            usage,
            "",
            "Config variants (--config=FILE:VARIANT) and the fields each changes:",
            *variants,
            "",
            *textwrap.wrap(
                f"Fields ({override}), each with its default, meaning and allowed values:", 100
            ),
            *[_line(*row) for row in fields],
            "",
        ]
    )


def _given(spec: str | None, shipped: tuple[str, ...]) -> tuple[list[str], object, str]:
    """(the variants' lines, the config whose defaults are listed, the file named in the
    usage) of the command line's --config=FILE[:VARIANT] (`spec`), or of the `shipped`
    files (umpjax/configs/`name`: the first one's defaults) when there is none."""
    from umpjax import cli, configs

    if spec is None:
        lines = [line for name in shipped for line in _variants(configs.path(name), name)]
        return lines, None, shipped[0]
    path = spec.split(":", 1)[0]
    return _variants(path, path), cli.load_config_file(spec), path


def training_help(spec: str | None = None) -> str:
    """train.py's --help: of the config file `spec` (FILE[:VARIANT], its defaults), or of
    il_rl.py and il.py (umpjax/configs/)."""
    variants, config, path = _given(spec, ("il_rl.py", "il.py"))
    return _document(
        "Train the GNN policy (README.md, docs/design.md §12).",
        f"  python train.py --config={path}[:VARIANT] --workdir=DIR [--config.FIELD=VALUE ...]",
        variants,
        training_fields(config),
        "--config.FIELD=VALUE"
        + ("; il.py has no td3 or apg block" if spec is None else f" of {spec}"),
    )


def evaluation_help(spec: str | None = None) -> str:
    """evaluate.py's --help: of the config file `spec` (FILE[:VARIANT], its defaults), or
    of evaluate.py (umpjax/configs/)."""
    variants, config, path = _given(spec, ("evaluate.py",))
    return _document(
        "Evaluate policies on cells (N, ρ, scenario, comm_interval) of the world "
        "(docs/design.md §13).",
        f"  python evaluate.py --config={path}[:VARIANT] --workdir=DIR [--config.FIELD=VALUE ...]",
        variants,
        evaluation_fields(config),
        f"--config.FIELD=VALUE{'' if spec is None else f' of {spec}'}; "
        f"{', '.join(_EVALUATION_LISTS)} take comma-separated lists, every combination one cell",
    )

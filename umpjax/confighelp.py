"""`--help` of train.py and evaluate.py, generated from the typed params so that it cannot
drift: every field of a config with its default and its allowed values, as the validators
word them, and its meaning; and the config files' variants with the fields they change.

The fields, defaults and allowed values come from the code (`hparams`' blocks and
`WorldParams` for training, `EvalParams` of `umpjax.evaluation.params` for evaluation):
the allowed values are the error message each validator gives for -1. The one
line of meaning per field is `MEANINGS` (tests/test_confighelp.py fails on a field without
one, or on a meaning of no field).
"""

from __future__ import annotations

import dataclasses
import re
import textwrap

# Shared by training (`world.<field>`) and evaluation (`<field>`): docs/design.md §3.
_WORLD = {
    "n_agents": "robots N (and as many goals)",
    "density": "robots per m²: the square's side is w = sqrt(N / density)",
    "radius": "robot radius R (m); closer than 2R is a collision",
    "min_separation": "start and goal positions are at least this far apart (m)",
    "dt": "time step (s)",
    "max_speed": "largest speed u_max (m/s); actions are clipped to it",
    "horizon": "steps T of an episode",
    "k": "nearest robots and goals each robot senses and talks to",
    "goal_sensing": "the goals a robot observes: nearest, or free (the nearest no other robot "
    "holds); evaluation: '' the checkpoint's",
    "coverage_radius": "a goal is covered by a robot within this distance (m)",
    "gamma": "discount of the discounted coverage (eq. 10)",
    "scenario": "start layout of robots and goals (docs/design.md §3)",
    "comm_interval": "s between communication rounds; 0: every step (training: 0 only)",
}

MEANINGS = {
    # run (training)
    "stages": "stages trained in order, comma-separated",
    "seed": "seed of the training's keys",
    "eval_sims": "held-out simulations after each epoch (Fig. 2)",
    "eval_seed": "seed of the held-out simulations",
    "epochs_per_chunk": "epochs per compiled call; logs and checkpoints between calls",
    "expert_warm_eps_start": "ε (m) at which the expert's warm solves start",
    "num_seeds": "independent seeds seed, seed + 1, ... trained in one program",
    **{f"world.{name}": meaning for name, meaning in _WORLD.items()},
    # network
    "network.features": "hidden features F per node",
    "network.filter_taps": "filter taps K: hops a layer's messages reach",
    "network.num_layers": "graph filter layers L",
    "network.mlp_layers": "layers L_MLP of each local MLP",
    "network.mlp_features": "hidden features G of the local MLPs",
    "network.aggregation": (
        "sum: eq. 14; edge: each message a function of sender and offset; "
        "attention: those messages weighed by a softmax over the neighbours"
    ),
    "network.time_feature": "every robot also observes t / T (the authors' code)",
    "network.memory": "floats of each robot's recurrent state, trained by APG (0: memoryless)",
    # il
    "il.epochs": "epochs of imitation learning",
    "il.trajectories": "trajectories collected per epoch",
    "il.buffer_size": "states the replay buffer holds",
    "il.batch_size": "states per update",
    "il.updates_per_epoch": "AdamW updates per epoch",
    "il.learning_rate": "learning rate at the start",
    "il.learning_rate_final": "cosine decay to it when it differs from learning_rate",
    "il.weight_decay": "AdamW weight decay",
    "il.expert_prob": "β at epoch 0: the probability that the expert drives (DAgger)",
    "il.expert_decay": "β decays by this factor per epoch",
    "il.action_noise": "σ (m/s) of the noise on the applied action (DART)",
    "il.velocity_dropout": "fraction of sampled states whose observed velocity is zeroed",
    "il.average_epochs": "the exported policy averages the last this many epochs' parameters",
    "il.rollout_group": "trajectories rolled out per batch (0: all at once)",
    # rl (TD3)
    "rl.epochs": "epochs of TD3",
    "rl.actor_frozen_epochs": "epochs that train the critic only",
    "rl.ramp_epochs": "epochs of the linear ramp to the final learning rates",
    "rl.critic_lr": "critic learning rate while the actor is frozen",
    "rl.critic_lr_final": "critic learning rate after the ramp",
    "rl.actor_lr_final": "actor learning rate after the ramp",
    "rl.trajectories": "noisy trajectories collected per epoch",
    "rl.buffer_size": "transitions the replay buffer holds",
    "rl.batch_size": "transitions per update",
    "rl.updates_per_epoch": "TD3 updates per epoch",
    "rl.weight_decay": "AdamW weight decay",
    "rl.alpha": "α of the reward (eq. 17): weight of the collision term",
    "rl.beta": "β of the reward (eq. 17)",
    "rl.gamma": "discount of the critic's return",
    "rl.tau": "target networks' Polyak rate",
    "rl.policy_delay": "critic updates per actor update",
    "rl.explore_noise": "σ (m/s) of the exploration noise",
    "rl.target_noise": "σ (m/s) of the target policy smoothing",
    "rl.target_noise_clip": "clip (m/s) of the target smoothing noise",
    "rl.bc_weight": "0: plain TD3; > 0: TD3+BC, the actor anchored to the expert",
    # apg
    "apg.epochs": "epochs of analytic policy gradients",
    "apg.trajectories": "rollouts per epoch",
    "apg.window": "steps per truncated window; divides the horizon",
    "apg.learning_rate": "Adam learning rate at the start",
    "apg.learning_rate_final": "cosine decay to it when it differs from learning_rate",
    "apg.max_grad_norm": "gradients clipped to this global norm",
    "apg.average_epochs": "the exported policy averages the last this many epochs' iterates",
    "apg.collision_weight": "weight of the hinge penalty on close robot pairs",
    "apg.safe_distance": "pairs closer than this (m) are penalized; > 2R",
    "apg.temperature": "temperature (m) of the softmin goal distance",
    "apg.coverage_cost": "softmin: each goal's distance to the robots; assigned: to its LSAP goal",
    "apg.collision_gamma": "per-step discount of the collision term (1: every step alike)",
    "apg.coverage_gamma": "per-step discount of the coverage term (0: the world's gamma; 1: "
    "every step alike)",
    "apg.n_agents": "team size of the APG rollouts (0: the world's)",
    "apg.team_sizes": "APG rollout team sizes, each in turn every epoch, e.g. 20,50,100",
    "apg.densities": "densities of the APG rollouts, cyclically, e.g. 0.5,1,2,5 ('': the world's)",
    # evaluation
    "policies": "policies evaluated, comma-separated (docs/design.md §6)",
    "checkpoint": "a train.py --workdir or a shipped policy's name (edge); for the gnn policies",
    "reference": "a policy of the run: every other row gets its paired difference to it",
    "num_sims": "simulations per cell (paper: 50)",
    "chunk": "at most this many simulations per compiled call (bounds memory)",
    "gif": "animate one rollout of each policy in the first cell",
    **{name: meaning for name, meaning in _WORLD.items() if name != "comm_interval"},
    "comm_interval": "s between communication rounds (a grid axis); 0: every step",
}
# evaluation's seed: the same name as the training's; its meaning is worded for both.
MEANINGS["seed"] = "seed of the keys (evaluation: of the initial conditions, paired)"
_EVALUATION_LISTS = ("policies", "n_agents", "density", "scenario", "comm_interval")
_ABSENT = object()  # a field the config file does not have


def _allowed(name: str, validate, default) -> str:
    """The allowed values of a field, as its validator words the error for -1."""
    try:
        validate(-1)
    except ValueError as error:
        message = str(error).split("\n")[0]
        prefix = re.match(rf"{re.escape(name)}=['\"]?-1['\"]?: ", message)
        if prefix:
            rest = message[prefix.end() :]
            if "allowed: " in rest:
                return "one of " + rest.split("allowed: ", 1)[1]
            rest = re.sub(r"^must be ", "", rest)
            return re.sub(r"^'-1' is not ", "", rest)
    return "True or False" if isinstance(default, bool) else "a string"


def _line(name: str, default, allowed: str) -> str:
    return "\n".join(
        [f"  {name} = {default!r}"]
        + textwrap.wrap(
            f"{MEANINGS[name]}; {allowed}", 100, initial_indent=" " * 6, subsequent_indent=" " * 6
        )
    )


def training_fields(config=None) -> list[tuple[str, object, str]]:
    """(qualified name, default, allowed values) of every field of a training config; the
    defaults are `config`'s (None: configs/il_rl.py's), the fields it lacks left out (the
    blocks of stages configs/il.py does not train)."""
    from umpjax.learning import hparams, stages
    from umpjax.sim.world import WorldParams

    if config is None:
        from umpjax.configs import il_rl

        config = il_rl.get_config()
    defaults = _flat(config)
    blocks = [("", hparams.RunParams), ("network", hparams.NetworkParams)]
    blocks += [(name, spec.params) for name, spec in stages.REGISTRY.items()]
    rows = []
    for block, params in blocks:
        for field in dataclasses.fields(params):
            name = f"{block}.{field.name}" if block else field.name
            check = field.metadata["check"]
            allowed = _allowed(name, lambda v, c=check, n=name: c(n, v), field.default)
            rows.append((name, defaults.get(name, _ABSENT), allowed))
    world = []
    for field in dataclasses.fields(WorldParams):
        allowed = _allowed(field.name, lambda v, n=field.name: WorldParams(**{n: v}), field.default)
        world.append((f"world.{field.name}", defaults.get(f"world.{field.name}", _ABSENT), allowed))
    return [row for row in rows[:7] + world + rows[7:] if row[1] is not _ABSENT]


def evaluation_fields(config=None) -> list[tuple[str, object, str]]:
    """(name, default, allowed values) of every field of an evaluation config; the defaults
    are `config`'s (None: configs/evaluate.py's)."""
    from umpjax.evaluation import params

    default = params.default_config()
    defaults = _flat(default if config is None else config)

    def validate(name):
        return lambda value: params.EvalParams.from_config(dict(default) | {name: value})

    return [
        (name, defaults[name], _allowed(name, validate(name), value))
        for name, value in default.items()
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
    """'shown:variant  field=value, ...' of each variant of the config file `path` (the ones
    its get_config's error names, as configs/il_rl.py's does), against the file's default;
    a config file that does not load is one line (`cli.ConfigFileError`)."""
    from umpjax import cli

    module = cli.load_config_module(path)
    try:
        module.get_config("\0")
        names = []
    except Exception as error:  # noqa: BLE001 — a file's own: it names its variants, or none
        said = str(error).split("knows", 1)
        names = [n for n in re.findall(r"'([^']*)'", said[-1]) if n] if len(said) == 2 else []
    base = _flat(cli.load_config_file(path))
    lines = [f"  {shown}  (its defaults)"]
    for variant in names:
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
            *[_line(name, default, allowed) for name, default, allowed in fields],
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
        + ("; il.py has no rl or apg block" if spec is None else f" of {spec}"),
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

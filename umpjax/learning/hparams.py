"""The whole training config, typed and validated once, at the boundary, before anything is
written or compiled.

`TrainingParams.from_config(config)` checks a training config (configs/il.py,
configs/il_rl.py): unknown fields, the run-level fields (`RunParams`), `world`
(`WorldParams`), `network` (`NetworkParams`) and the block of every stage, which is the
`params` of its `stages.StageSpec` under the stage's name (`il`, `td3`, `apg`: each in its
folder, umpjax/learning/<stage>/params.py). A bad value is one line, `<field>=<value>:
<what is allowed>`, e.g. `td3.ramp_epochs=0: must be an integer >= 1`. The blocks'
defaults are the paper's settings; configs/*.py are built from them, so each default
exists once, and a field missing from an older workdir's config.json takes its default
here (the one place that migrates old fields; old stage names: `policy_names.RENAMED`).
"""

from __future__ import annotations

import dataclasses

from umpjax.learning import stages
from umpjax.policies import policy_names
from umpjax.policies.network_params import NetworkParams
from umpjax.runtime.config import (
    COUNT,
    POSITIVE,
    SEED,
    SEED_LIMIT,
    Block,
    Check,
    field,
    parse_list,
    refuse_unknown,
    require,
)
from umpjax.sim.world import WorldParams


@dataclasses.dataclass(frozen=True)
class RunParams(Block):
    """The run-level fields of a training config."""

    stages: str = field(
        "il",
        Check(
            "registered stages (docs/design.md §2), comma-separated, in order",
            lambda name, value: parse_stages(value),
        ),
        "stages trained in order, comma-separated ('il', 'il,td3', 'il,apg')",
    )
    seed: int = field(0, SEED, "seed of the training's keys")
    eval_sims: int = field(10, COUNT, "held-out simulations after each epoch (paper: 10, Fig. 2)")
    eval_seed: int = field(
        10_000, SEED, "seed of the held-out simulations (training draws from `seed`)"
    )
    epochs_per_chunk: int = field(
        1, COUNT, "epochs per compiled call; Python logs and checkpoints between calls"
    )
    # The expert re-solves states that the GNN visited (umpjax.policies.policies.lsap_solve);
    # the result is still ε_final-optimal.
    expert_warm_eps_start: float = field(
        0.01, POSITIVE, "ε (m) at which the expert's warm solves start"
    )
    num_seeds: int = field(
        1,
        COUNT,
        "independent seeds seed, seed + 1, ... trained in one program (vmap over a seed "
        "axis), each in its `seed_<seed>` workdir (docs/design.md §19)",
    )

    def _check_fields(self):
        require(
            self.seed + self.num_seeds <= SEED_LIMIT,
            f"num_seeds={self.num_seeds!r}: seeds {self.seed}..{self.seed + self.num_seeds - 1} "
            f"pass {SEED_LIMIT - 1}, the largest seed",
        )


# Fields that change how often a run logs and checkpoints, not what it computes: a rerun of a
# workdir may change them when asked to (train.py --allow_config_change).
LOGGING_FIELDS = ("epochs_per_chunk",)


def parse_stages(value) -> tuple[str, ...]:
    """'il,td3' -> ('il', 'td3'); ValueError naming the value (an earlier version's name,
    `policy_names.RENAMED`, with today's)."""
    names = parse_list("stages", value, empty=True)
    allowed = ", ".join(stages.REGISTRY)
    for stage in names:
        renamed = policy_names.current(stage)
        require(
            stage in stages.REGISTRY,
            f"stages={value!r}: unknown stage {stage!r}"
            + (f", which is called {renamed!r}" if renamed != stage else "")
            + f"; allowed: {allowed} (comma-separated, in order)",
        )
    require(bool(names), f"stages={value!r}: name at least one of {allowed}")
    for stage in names:
        upstream = stages.REGISTRY[stage].starts_from
        require(
            upstream is None or upstream in stages.REGISTRY,
            f"stages={value!r}: stage {stage!r} starts from {upstream!r}, which is not "
            f"registered; allowed: {allowed}",
        )
    return names


def world_from_config(config) -> WorldParams:
    """`WorldParams` of a `world` block; errors name the field as `world.<field>`."""
    known = {f.name for f in dataclasses.fields(WorldParams)}
    refuse_unknown("world", config, known)
    try:
        world = WorldParams.from_config(config)
    except ValueError as error:
        raise ValueError(f"world.{error}") from None
    if world.comm_interval:
        raise ValueError(
            f"world.comm_interval={world.comm_interval!r}: training exchanges messages every "
            f"step; a communication delay is an evaluation axis (docs/design.md §8): use 0"
        )
    return world


@dataclasses.dataclass(frozen=True)
class TrainingParams:
    """A whole validated training config."""

    run: RunParams
    world: WorldParams
    network: NetworkParams
    blocks: dict[str, Block]  # stage name -> its block, for every block in the config

    @property
    def stages(self) -> tuple[str, ...]:
        return parse_stages(self.run.stages)

    @classmethod
    def from_config(cls, config) -> TrainingParams:
        """Validates every field of `config`; raises ValueError with one line."""
        run_fields = {f.name for f in dataclasses.fields(RunParams)}
        known = run_fields | {"world", "network", *stages.REGISTRY}
        for old, new in policy_names.RENAMED.items():
            require(
                old not in config or old in known,
                f"{old}: no such config block; the stage is called {new!r} (config.{new})",
            )
        refuse_unknown("", config, known)
        run = RunParams.from_config({k: config[k] for k in run_fields if k in config})
        for stage in parse_stages(run.stages):
            require(
                stage in config,
                f"stages={run.stages!r}: the config has no {stage!r} "
                f"block (configs/il_rl.py has every stage's)",
            )
        for block in ("world", "network"):
            require(block in config, f"{block}: the config has no {block!r} block")
        params = cls(
            run=run,
            world=world_from_config(config["world"]),
            network=NetworkParams.from_config(config["network"]),
            blocks={
                stage: spec.params.from_config(config[stage])
                for stage, spec in stages.REGISTRY.items()
                if stage in config
            },
        )
        for stage in params.stages:
            params.blocks[stage].check_world(params.world)
        return params


def flatten(params: TrainingParams, stages) -> dict:
    """'field' (run), 'world.field', 'network.field' and '<stage>.field' for each of
    `stages` -> value; a stage without a block maps '<stage>' to 'absent'. The run's
    `stages` is left out: running fewer or more stages changes no stage's numbers."""
    flat = {
        name: value for name, value in dataclasses.asdict(params.run).items() if name != "stages"
    }
    blocks = {"world": params.world, "network": params.network} | {
        stage: params.blocks.get(stage) for stage in stages
    }
    for block, values in blocks.items():
        if values is None:
            flat[block] = "absent"
        else:
            flat.update({f"{block}.{k}": v for k, v in dataclasses.asdict(values).items()})
    return flat


def differences(old: TrainingParams, new: TrainingParams, stages) -> dict:
    """name -> (old value, new value) of the fields of `flatten` that differ."""
    a, b = flatten(old, stages), flatten(new, stages)
    return {
        name: (a.get(name, "absent"), b.get(name, "absent"))
        for name in list(a) + [n for n in b if n not in a]
        if a.get(name, "absent") != b.get(name, "absent")
    }

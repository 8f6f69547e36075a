"""The evaluation settings, typed and validated once: `EvalParams`, a frozen dataclass built
like the training's blocks (`umpjax.runtime.config.Block`: each field's default, check and
help in its declaration, the checks between fields in `_check_fields`).

`EvalParams.from_config(config)` validates a flat config (configs/evaluate.py,
`default_config`), the world's fields (`WorldParams` but its axes) beside the evaluation's;
a field the config lacks takes its default. Every world of the grid is built here, so a
bad N, ρ or k fails before anything runs; a bad value is one line naming it and what is
allowed. What needs the files (the checkpoint's stages, the memory gate) is checked by
`plans.make_plan`, which makes the run's `Plan` from the params.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import ml_collections

from umpjax.policies import policy_names
from umpjax.reporting.grid import AXES
from umpjax.runtime.config import (
    BOOL,
    COUNT,
    SEED,
    Block,
    Check,
    field,
    parse_list,
    refuse_unknown,
    unchecked,
)
from umpjax.sim.world import GOAL_SENSING, WorldParams

# The world's fields that are one value for every cell of the grid (its axes are lists);
# the goals a learned policy observes are its checkpoint's (`EvalParams.goal_sensing`).
WORLD_FIELDS = tuple(
    f.name for f in dataclasses.fields(WorldParams) if f.name not in (*AXES, "goal_sensing")
)


def parse_ints(name: str, value) -> tuple[int, ...]:
    """'20,50,100' (or 100, or [20, 50]) -> (20, 50, 100); ValueError naming the value."""
    return parse_list(name, value, int)


def parse_floats(name: str, value, allow_zero: bool = False) -> tuple[float, ...]:
    """'0.5,1' (or 1.0, or [0.5, 1]) -> (0.5, 1.0); ValueError naming the value."""
    return parse_list(name, value, float, "non-negative" if allow_zero else "positive")


def parse_policies(value) -> tuple[str, ...]:
    """'lsap,hop1,gnn' (or a list) -> ('lsap', 'hop1', 'gnn'); ValueError naming an unknown
    name and the allowed ones. An earlier version's name is read as today's ('gnn_rl' ->
    'gnn_td3', `policy_names.current`)."""
    names = tuple(policy_names.current(name) for name in parse_list("policies", value))
    for name in names:
        if not (policy_names.is_baseline(name) or policy_names.is_learned(name)):
            raise ValueError(f"policies={value!r}: {policy_names.unknown(name)}")
    return names


def _check_checkpoint(name: str, value) -> None:
    if not isinstance(value, str):
        raise ValueError(
            f"{name}={value!r}: must be a path (a training or exported workdir) or '' for none"
        )


def _check_goal_sensing(name: str, value) -> None:
    if value != "" and value not in GOAL_SENSING:
        raise ValueError(
            f"{name}={value!r}: allowed: '' (the checkpoint's), {', '.join(GOAL_SENSING)}"
        )


def _check_comm_intervals(value, intervals: Sequence[float], world: WorldParams) -> None:
    """Each Δ at most the horizon and a whole number (>= 1) of steps of dt, no two the
    same number of steps; ValueError in one line naming the value (`WorldParams` checks
    the multiple of dt within its tolerance)."""
    seconds = world.horizon * world.dt
    steps = {}
    for interval in intervals:
        if interval > seconds:
            raise ValueError(
                f"comm_interval={value!r}: {interval!r} is longer than the horizon "
                f"({world.horizon} steps of dt={world.dt} = {seconds:g} s); allowed: 0 to "
                f"{seconds:g} s"
            )
        count = round(interval / world.dt)
        if interval > 0 and count == 0:
            raise ValueError(
                f"comm_interval={value!r}: {interval!r} is less than one step of "
                f"dt={world.dt}; give 0 (every step) or a multiple of dt"
            )
        if count in steps:
            raise ValueError(
                f"comm_interval={value!r}: {steps[count]!r} and {interval!r} are the same "
                f"interval, {count} step{'s' * (count != 1)} of dt={world.dt}; give each once"
            )
        steps[count] = interval


def delay_free(name: str) -> bool:
    """A baseline that exchanges no messages, so that a communication delay leaves it
    unchanged (the learned policies model one: `policies.delayed`)."""
    return policy_names.baseline(name).delay_free


@dataclasses.dataclass(frozen=True)
class EvalParams(Block):
    """The evaluation settings: Table I's by default (N=100, ρ=1, 50 simulations). Lists
    are comma-separated strings (or lists)."""

    policies: str = field(
        "lsap,capt,hop0,hop1",
        Check(
            "baselines and learned policies, comma-separated (docs/design.md §6)",
            lambda name, value: parse_policies(value),
        ),
        "policies evaluated: lsap, capt, hop0, hopD (D >= 1); gnn (the latest stage of "
        "checkpoint), gnn_<stage>",
    )
    checkpoint: str = field(
        "",
        Check("a path (a training or exported workdir) or '' for none", _check_checkpoint),
        "a train.py --workdir or a shipped policy's name (edge); for the gnn policies",
    )
    # Every combination of these is one cell, one row of results.json.
    n_agents: str = field(
        "100", Check("integers, comma-separated", parse_ints), "robots N of each cell"
    )
    density: str = field(
        "1.0",
        Check("positive numbers, comma-separated", parse_floats),
        "robots per m² of each cell: the square's side is w = sqrt(N / density)",
    )
    scenario: str = field(
        "uniform",
        Check("start layouts, comma-separated", parse_list),
        "start layouts of robots and goals (docs/design.md §3), e.g. uniform,circle",
    )
    comm_interval: str = field(
        "0",
        Check(
            "non-negative numbers, comma-separated: multiples of dt up to the horizon",
            lambda name, value: parse_floats(name, value, True),
        ),
        "s between communication rounds (a grid axis); 0: every step",
    )
    num_sims: int = field(50, COUNT, "simulations per cell (paper: 50)")
    seed: int = field(
        0, SEED, "seed of the initial conditions, which depend on (seed, N, ρ) only: paired"
    )
    chunk: int = field(50, COUNT, "at most this many simulations per compiled call (bounds memory)")
    gif: bool = field(True, BOOL, "animate one rollout of each policy in the first cell")
    reference: str = field(
        "",
        unchecked("one of policies (num_sims >= 2), or '' for no paired differences"),
        "a policy of the run: every other row of a cell gets the mean paired difference to "
        "it on the same worlds and its 95 % interval",
    )
    goal_sensing: str = field(
        "",
        Check(f"'' (the checkpoint's), {', '.join(GOAL_SENSING)}", _check_goal_sensing),
        "the goals the learned policies observe (`WorldParams.goal_sensing`): '' the ones "
        "the checkpoint was trained with; the baselines plan with the nearest goals",
    )
    # The world of docs/design.md §3 but the axes, at the first cell's N and ρ (the flat
    # fields of the config, beside the evaluation's).
    world: WorldParams = field(
        WorldParams(), unchecked("a WorldParams"), "the world's fields but the axes"
    )

    @property
    def policy_names(self) -> tuple[str, ...]:
        return parse_policies(self.policies)

    @property
    def team_sizes(self) -> tuple[int, ...]:
        return parse_ints("n_agents", self.n_agents)

    @property
    def densities(self) -> tuple[float, ...]:
        return parse_floats("density", self.density)

    @property
    def scenarios(self) -> tuple[str, ...]:
        return parse_list("scenario", self.scenario)

    @property
    def comm_intervals(self) -> tuple[float, ...]:
        return parse_floats("comm_interval", self.comm_interval, allow_zero=True)

    def _check_fields(self):
        names, reference = self.policy_names, policy_names.current(self.reference or "")
        if reference and reference not in names:
            raise ValueError(
                f"reference={reference!r}: must be one of policies={self.policies!r}, or '' "
                f"for no paired differences"
            )
        if reference and self.num_sims < 2:
            raise ValueError(
                f"reference={reference!r}: a paired difference's interval needs num_sims >= 2 "
                f"(num_sims={self.num_sims}); or reference='' for none"
            )
        talking = [n for n in names if not (policy_names.is_learned(n) or delay_free(n))]
        if any(c > 0 for c in self.comm_intervals) and talking:
            free = [n for n in policy_names.BASELINES if delay_free(n)]
            raise ValueError(
                f"comm_interval={self.comm_interval!r}: {', '.join(talking)} do not model "
                f"a communication delay; evaluate them at comm_interval=0 (the gnn policies "
                f"and {', '.join(free)} take any)"
            )
        _check_comm_intervals(self.comm_interval, self.comm_intervals, self.world)
        for n in self.team_sizes:
            for density in self.densities:
                for scenario in self.scenarios:
                    for comm_interval in self.comm_intervals:  # validates (raises ValueError)
                        self.world.replace(
                            n_agents=n,
                            density=density,
                            scenario=scenario,
                            comm_interval=comm_interval,
                        )

    @classmethod
    def from_config(cls, config) -> EvalParams:
        """Validates a flat evaluation config (`default_config`'s fields); ValueError in one
        line."""
        own = [f.name for f in dataclasses.fields(cls) if f.name != "world"]
        refuse_unknown("", config, own + list(WORLD_FIELDS))
        values = {name: config[name] for name in own if name in config}
        first = {  # the world is built at the first cell
            "n_agents": parse_ints("n_agents", values.get("n_agents", cls.n_agents))[0],
            "density": parse_floats("density", values.get("density", cls.density))[0],
        }
        world = {name: config[name] for name in WORLD_FIELDS if name in config}
        return super().from_config(values | {"world": WorldParams.from_config(world | first)})

    def to_config_dict(self) -> dict:
        """The flat config: the evaluation's fields, then the world's but the axes."""
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        world = dataclasses.asdict(values.pop("world"))
        return values | {name: world[name] for name in WORLD_FIELDS}


VARIANTS = ("grid",)  # default_config's variants besides the default ('')


def default_config(variant: str | None = None) -> ml_collections.ConfigDict:
    """The evaluation settings of configs/evaluate.py, `EvalParams`' defaults: Table I
    (N=100, ρ=1, 50 simulations), or with `variant='grid'` the 25 cells of Table II and
    Figs. 4–6."""
    config = ml_collections.ConfigDict(EvalParams().to_config_dict())
    if variant == "grid":
        # Table II / Figs. 4–6: N = 20..500 robots at ρ = 0.2..5 robots per m².
        config.n_agents = "20,50,100,200,500"
        config.density = "0.2,0.5,1,2,5"
        config.gif = False
    elif variant not in (None, ""):
        raise ValueError(f"variant={variant!r}: configs/evaluate.py knows '' and 'grid'")
    return config

"""What an evaluation runs: `make_plan` checks the validated settings (`EvalParams`)
against the checkpoint and the memory and makes the run's `Plan` of them, and
`load_learned` reads the learned policies of its checkpoint before any cell runs."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

from umpjax.evaluation import cells, memory
from umpjax.evaluation.params import EvalParams
from umpjax.learning import hparams
from umpjax.policies import policy_names
from umpjax.reporting.grid import Grid
from umpjax.sim.world import WorldParams
from umpjax.storage import pretrained

# The world's fields that shape a learned policy's input: the observation holds the k
# nearest goals and robots (docs/design.md §4); the radii, dt and the rest do not enter it.
SENSING_FIELDS = ("k",)


@dataclasses.dataclass(frozen=True)
class Plan:
    """A validated evaluation: what to run (the policies and the axes' values, its `grid`),
    and the world of every cell."""

    grid: Grid
    num_sims: int
    seed: int
    chunk: int
    gif: bool
    checkpoint: str  # resolved: absolute, symbolic links and trailing slash gone ('' none)
    world: WorldParams  # the axes' fields are replaced per cell
    stages: dict  # learned policy name -> the checkpoint stage it loads ('il', 'td3', ...)
    reference: str = ""  # the policy of the paired differences ('' none)

    def params(
        self, n_agents: int, density: float, scenario: str, comm_interval: float
    ) -> WorldParams:
        """The world of the cell (N, ρ, scenario, comm_interval)."""
        return self.world.replace(
            n_agents=n_agents, density=density, scenario=scenario, comm_interval=comm_interval
        )


def _learned_stages(names: Sequence[str], checkpoint: str, world: WorldParams) -> dict:
    """Learned policy name -> its checkpoint stage; refuses a world whose sensing differs
    from the one the checkpoint was trained in."""
    learned = [n for n in names if policy_names.is_learned(n)]
    trained = _trained_world(checkpoint) if checkpoint else None  # given: checked, used or not
    if not learned:
        return {}
    if not checkpoint:
        raise ValueError(
            f"policies={','.join(names)!r}: {', '.join(learned)} "
            f"{'needs' if len(learned) == 1 else 'need'} "
            f"--config.checkpoint=DIR (the --workdir of a train.py run)"
        )
    from umpjax.storage import checkpoints

    for field in SENSING_FIELDS:
        if getattr(world, field) != getattr(trained, field):
            raise ValueError(
                f"{field}={getattr(world, field)!r}: the policies in "
                f"checkpoint={checkpoint!r} were trained with world.{field}="
                f"{getattr(trained, field)!r}; evaluate with --config.{field}="
                f"{getattr(trained, field)!r}"
            )
    stages = {}
    first_seed = seed_workdirs(checkpoint)[0]
    for name in learned:
        try:
            stages[name] = policy_names.LEARNED[name] or checkpoints.latest_stage(first_seed)
        except FileNotFoundError as error:
            raise ValueError(str(error)) from None
        if not checkpoints.has_policy(first_seed, stages[name]):
            raise ValueError(
                f"checkpoint={checkpoint!r}: policy {name} needs a "
                f"'{stages[name]}' checkpoint, and there is none under "
                f"{checkpoints.stage_dir(first_seed, stages[name])}"
            )
    return stages


def _trained_world(checkpoint: str) -> WorldParams:
    """The world the training or exported workdir `checkpoint` was trained in; ValueError
    in one line if it is not such a workdir (no directory, no config.json of train.py)."""
    if not os.path.isdir(checkpoint):
        raise ValueError(f"checkpoint={checkpoint!r}: no such directory")
    from umpjax.storage import checkpoints  # orbax: only a given checkpoint needs it

    try:
        return hparams.world_from_config(checkpoints.read_config(checkpoint).world)
    except FileNotFoundError as error:  # names the checkpoint
        raise ValueError(str(error)) from None


def seed_workdirs(checkpoint: str) -> list[str]:
    """The one-seed workdirs of a training workdir: itself, or its `seed_<seed>` ones when
    it was trained with `num_seeds` > 1 (docs/design.md §19)."""
    from umpjax.storage import checkpoints

    return checkpoints.seed_workdirs(checkpoint, checkpoints.read_config(checkpoint))


def make_plan(params: EvalParams) -> Plan:
    """The `Plan` of the validated settings `params` (a config is validated once, at the
    command line: `EvalParams.from_config`), once the checkpoint of its learned policies
    and the memory of its cells are checked. Raises ValueError with one line naming the
    bad value and what is allowed, TypeError in one line for anything but an `EvalParams`.
    """
    if not isinstance(params, EvalParams):
        raise TypeError(
            f"params={type(params).__name__}: not an EvalParams; validate a config with "
            f"EvalParams.from_config(config)"
        )
    names, ns, world = params.policy_names, params.team_sizes, params.world
    num_sims, gif = params.num_sims, params.gif
    # a directory, or a shipped policy's name (`checkpoint=edge`)
    checkpoint = (
        os.path.realpath(pretrained.resolve(params.checkpoint)) if params.checkpoint else ""
    )
    stages = _learned_stages(names, checkpoint, world)
    world = world.replace(  # validates the largest team's world (raises ValueError)
        goal_sensing=params.goal_sensing
        or (_trained_world(checkpoint).goal_sensing if stages else "nearest")
    )
    world.replace(n_agents=max(ns))
    seeds = len(seed_workdirs(checkpoint)) if stages else 1
    sims_per_call = cells.chunks(num_sims, params.chunk)[1]
    all_pairs = any(n in ("lsap", "capt") for n in names)
    call = memory.rollout_bytes(max(ns), sims_per_call, world.horizon, all_pairs) + (
        memory.trajectory_bytes(max(ns), sims_per_call, world.horizon) if gif else 0
    )
    memory.check(
        call,
        f"n_agents={max(ns)}, horizon={world.horizon}: a compiled call of "
        f"{sims_per_call} simulations",
        "n_agents, horizon or chunk",
    )
    rows = len(names) * len(ns) * len(params.densities) * len(params.scenarios)
    rows *= len(params.comm_intervals)
    memory.check(
        call + memory.evaluation_bytes(max(ns), num_sims * seeds, world.horizon, rows, gif),
        f"num_sims={num_sims}"
        + (f" of each of {seeds} seeds (num_seeds of the checkpoint)" if seeds > 1 else "")
        + f", horizon={world.horizon}, {rows} cells: the simulations' results, their "
        f"bootstrap" + (" and the animation" if gif else ""),
        "num_sims" + (", gif" if gif else "") + " or the number of cells",
    )
    return Plan(
        grid=Grid(names, ns, params.densities, params.scenarios, params.comm_intervals),
        num_sims=num_sims,
        seed=params.seed,
        chunk=params.chunk,
        gif=gif,
        checkpoint=checkpoint,
        world=world,
        stages=stages,
        reference=params.reference or "",
    )


def load_learned(plan: Plan, log=None) -> dict:
    """Learned policy name -> (actor, its parameters, the epoch of its step) of each seed of
    the checkpoint, loaded before any cell runs (a checkpoint that cannot be read, or
    holds non-finite parameters, is refused before any work); `policies.delayed` makes
    the policy of a cell's comm_interval. A stage's newest finished step is loaded; `log`
    gets one line per policy saying which, and whether the checkpoint is still training."""
    from umpjax.learning import trained

    try:
        learned = {
            name: [
                (actor, params, record.get("epoch"))
                for actor, params, record in (
                    trained.load_actor_params(d, stage) for d in seed_workdirs(plan.checkpoint)
                )
            ]
            for name, stage in plan.stages.items()
        }
    except FileNotFoundError as error:
        raise ValueError(str(error)) from None
    owner = trained.training_owner(plan.checkpoint) if learned else None
    training = owner is not None
    for name, seeds in learned.items() if log else ():
        log(
            f"{name}: {plan.stages[name]} epoch "
            f"{','.join(str(epoch) for _, _, epoch in seeds)} of {plan.checkpoint}"
            + (f" (still training, process {owner}: the newest finished step)" if training else "")
        )
    return learned

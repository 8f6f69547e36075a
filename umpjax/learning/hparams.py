"""Typed, validated training hyperparameters: every config block becomes a frozen dataclass
once, at the boundary, before anything is written or compiled.

`TrainingParams.from_config(config)` checks a whole training config (configs/il.py,
configs/il_rl.py): unknown fields, the run-level fields, `world` (`WorldParams`), `network`
and the block of every stage. A bad value is one line, `<field>=<value>: <what is
allowed>`, e.g. `rl.ramp_epochs=0: must be an integer >= 1`. The dataclasses' defaults are
the paper's settings; configs/*.py are built from them, so each default exists once, and a
field missing from an older workdir's config.json takes its default here (the one place
that migrates old configs).

Each field declares its check in its metadata (`_integer`, `_number`); checks between
fields live in the block's `_check_fields`, checks against the world in its `check_world`.
A stage's block is the `params` of its `stages.StageSpec`, under the stage's name (the key
of its block in the config): a new stage's block is validated with the stage's own
`Block` subclass and nothing here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

from umpjax.learning import stages
from umpjax.policies import gnn
from umpjax.sim.world import WorldParams

SEED_LIMIT = 2**32  # seeds are in [0, 2**32): jax.random.PRNGKey's range on every backend


def _integer(low: int, high: int | None = None):
    """A check: an integer in [low, high] (high None: no upper bound)."""
    allowed = f">= {low}" if high is None else f"between {low} and {high}"

    def check(name, value):
        if (
            isinstance(value, bool)
            or not isinstance(value, int)
            or value < low
            or (high is not None and value > high)
        ):
            raise ValueError(f"{name}={value!r}: must be an integer {allowed}")

    return check


def _number(low: float, high: float = math.inf, low_open: bool = False, high_open: bool = False):
    """A check: a finite number in the interval from low to high (open or closed ends)."""
    interval = (
        ("(" if low_open else "[")
        + f"{low:g}, "
        + ("inf)" if high == math.inf else f"{high:g}" + (")" if high_open else "]"))
    )

    def check(name, value):
        ok = (
            not isinstance(value, bool)
            and isinstance(value, (int, float))
            and math.isfinite(value)
            and (value > low if low_open else value >= low)
            and (value < high if high_open else value <= high)
        )
        if not ok:
            raise ValueError(f"{name}={value!r}: must be a finite number in {interval}")

    return check


def field(default, check):
    """A `Block` field: its default, and its check `(qualified name, value) -> None`
    (ValueError in one line), e.g. `COUNT`."""
    return dataclasses.field(default=default, metadata={"check": check})


def _choice(allowed: tuple[str, ...]):
    """A check: one of the strings `allowed`."""

    def check(name, value):
        if value not in allowed:
            raise ValueError(f"{name}={value!r}: must be one of {', '.join(allowed)}")

    return check


def check_bool(name, value):
    """A check: True or False."""
    if not isinstance(value, bool):
        raise ValueError(f"{name}={value!r}: must be True or False")


COUNT = _integer(1)  # an integer >= 1
_RATE = _number(0.0, low_open=True)  # a learning rate: finite, > 0
_NONNEGATIVE = _number(0.0)
_FRACTION = _number(0.0, 1.0)
check_seed = _integer(0, SEED_LIMIT - 1)


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


@dataclasses.dataclass(frozen=True)
class Block:
    """A config block as a frozen, hashable dataclass (a valid static jit argument).

    Subclasses declare fields with `field(default, check)` and set `name` (the block's key
    in the config, the prefix of its error messages).
    """

    name: ClassVar[str] = ""

    def split_batches(self) -> dict[str, int]:
        """Qualified field -> size of each batch the stage splits over the devices
        (docs/design.md §19)."""
        return {}

    def __post_init__(self):
        for f in dataclasses.fields(self):
            f.metadata["check"](self._qualified(f.name), getattr(self, f.name))
        self._check_fields()

    def _qualified(self, field: str) -> str:
        return f"{self.name}.{field}" if self.name else field

    def _check_fields(self) -> None:
        """Checks between fields (each field alone is checked already)."""

    def check_world(self, world: WorldParams) -> None:
        """Checks against the world the stage trains in; ValueError in one line."""

    @classmethod
    def _migrate(cls, values: dict) -> dict:
        """Fills fields that configs written by older versions lack (default: the field's
        default, which is the setting those versions used)."""
        return values

    @classmethod
    def from_config(cls, config) -> Block:
        """Builds the block from a mapping of its fields; an unknown field is an error."""
        known = {f.name: f for f in dataclasses.fields(cls)}
        refuse_unknown(cls.name, config, known)
        values = {name: config[name] for name in known if name in config}
        for name, value in values.items():  # JSON and flags may write 3.0 for 3
            if (
                isinstance(known[name].default, int)
                and isinstance(value, float)
                and value.is_integer()
            ):
                values[name] = int(value)
        return cls(**cls._migrate(values))

    def to_config_dict(self) -> dict:
        return dataclasses.asdict(self)


def refuse_unknown(block: str, config, known) -> None:
    """ValueError naming the first field of `config` not in `known` ('il.foo')."""
    for name in config.keys():
        if name not in known:
            where = f"{block}.{name}" if block else name
            raise ValueError(f"{where}: no such config field; known: {', '.join(sorted(known))}")


@dataclasses.dataclass(frozen=True)
class NetworkParams(Block):
    """The network of the actor and the critics; the defaults, the paper's (§IV-A), are
    `gnn.Network`'s."""

    name: ClassVar[str] = "network"
    features: int = field(gnn.Network.features, COUNT)
    filter_taps: int = field(gnn.Network.filter_taps, COUNT)
    num_layers: int = field(gnn.Network.num_layers, COUNT)
    mlp_layers: int = field(gnn.Network.mlp_layers, COUNT)
    mlp_features: int = field(gnn.Network.mlp_features, COUNT)
    # How a filter tap gathers the neighbours' features: "sum", eq. 14's S Z; "edge", each
    # message a function of the sender's features and offset (gnn.EdgeMessages);
    # "attention", those messages weighed by a softmax over the in-edges
    # (gnn.AttentionMessages). Neither is in the paper.
    aggregation: str = field(gnn.Network.aggregation, _choice(gnn.AGGREGATIONS))
    # Every robot also observes t / T (the authors' code does; not in the paper's text).
    time_feature: bool = field(False, check_bool)
    # Floats of each robot's recurrent state (a GRU over its last-layer features, read
    # back through weights that start at zero; gnn.GNN); 0: the paper's memoryless GNN.
    # IL and TD3 train with the state at zero; APG trains it through time.
    memory: int = field(0, _integer(0))

    def _check_fields(self):
        heads = gnn.AttentionMessages.heads
        _require(
            self.aggregation != "attention" or self.features % heads == 0,
            f"network.features={self.features!r}: network.aggregation='attention' needs "
            f"a multiple of its {heads} heads",
        )


@dataclasses.dataclass(frozen=True)
class ILParams(Block):
    """Imitation learning (§III-B, §IV-A): AdamW lr 5e-4, weight decay 1e-8, batch 512
    states, 161 epochs of 100 trajectories, a buffer of 100,000 states;
    β(epoch) = 0.5·0.99^epoch (authors' code)."""

    name: ClassVar[str] = "il"
    epochs: int = field(161, COUNT)
    trajectories: int = field(100, COUNT)
    buffer_size: int = field(100_000, COUNT)
    batch_size: int = field(512, COUNT)
    updates_per_epoch: int = field(40, COUNT)
    learning_rate: float = field(5e-4, _RATE)
    # != learning_rate: cosine decay to it over all updates (umpjax.learning.imitation).
    learning_rate_final: float = field(5e-4, _RATE)
    weight_decay: float = field(1e-8, _NONNEGATIVE)
    expert_prob: float = field(0.5, _FRACTION)
    expert_decay: float = field(0.99, _FRACTION)
    # σ of the noise on the driver's applied action (DART); 0 in the paper.
    action_noise: float = field(0.0, _NONNEGATIVE)
    # Fraction of the sampled states whose observed velocity is zeroed; 0 in the paper.
    velocity_dropout: float = field(0.0, _FRACTION)
    # The exported policy averages the parameters after each of the last this many
    # epochs (stochastic weight averaging); 1 in the paper: the last epoch's.
    average_epochs: int = field(1, COUNT)
    # Trajectories rolled out per batch, batches one after the other (0: all at once).
    rollout_group: int = field(0, _integer(0))

    def _check_fields(self):
        _require(
            self.batch_size <= self.buffer_size,
            f"il.buffer_size={self.buffer_size!r}: must be >= "
            f"il.batch_size={self.batch_size} (a batch is drawn from the buffer)",
        )
        _require(
            self.average_epochs <= self.epochs,
            f"il.average_epochs={self.average_epochs!r}: must be between 1 (export the "
            f"last epoch's parameters) and il.epochs={self.epochs}",
        )
        _require(
            not self.rollout_group or self.trajectories % self.rollout_group == 0,
            f"il.rollout_group={self.rollout_group!r}: must be 0 (all trajectories in "
            f"one batch) or divide il.trajectories={self.trajectories}",
        )

    def split_batches(self):
        group = "il.rollout_group" if self.rollout_group else "il.trajectories"
        return {group: self.rollout_group or self.trajectories, "il.batch_size": self.batch_size}

    @classmethod
    def _migrate(cls, values):
        # Before learning_rate_final existed the rate was constant.
        if "learning_rate" in values:
            values.setdefault("learning_rate_final", values["learning_rate"])
        return values


@dataclasses.dataclass(frozen=True)
class TD3Params(Block):
    """TD3 fine-tuning (§IV-B): actor frozen for 100 epochs (critic lr 1e-4), then 50
    epochs of linear ramp to actor 1e-5 / critic 5e-5, constant to epoch 500; α=30, β=0.1
    (eq. 17); τ=0.005, policy delay 2, γ=0.99; the rest as in IL. Noise scales
    (unspecified in the paper) are TD3's defaults relative to u_max = 0.5 m/s:
    exploration σ = 0.1·a_max, target smoothing σ = 0.2·a_max clipped at 0.5·a_max."""

    name: ClassVar[str] = "rl"
    epochs: int = field(500, COUNT)
    actor_frozen_epochs: int = field(100, _integer(0))
    ramp_epochs: int = field(50, COUNT)
    critic_lr: float = field(1e-4, _RATE)
    critic_lr_final: float = field(5e-5, _RATE)
    actor_lr_final: float = field(1e-5, _RATE)
    trajectories: int = field(100, COUNT)
    buffer_size: int = field(100_000, COUNT)
    batch_size: int = field(512, COUNT)
    updates_per_epoch: int = field(40, COUNT)
    weight_decay: float = field(1e-8, _NONNEGATIVE)
    alpha: float = field(30.0, _NONNEGATIVE)
    beta: float = field(0.1, _number(0.0, low_open=True))
    gamma: float = field(0.99, _number(0.0, 1.0, low_open=True))
    tau: float = field(0.005, _number(0.0, 1.0, low_open=True))
    policy_delay: int = field(2, COUNT)
    explore_noise: float = field(0.05, _NONNEGATIVE)
    target_noise: float = field(0.1, _NONNEGATIVE)
    target_noise_clip: float = field(0.25, _NONNEGATIVE)
    # 0: the paper's plain TD3 actor objective; > 0: TD3+BC (see umpjax/learning/td3.py).
    bc_weight: float = field(0.0, _NONNEGATIVE)

    def _check_fields(self):
        _require(
            self.batch_size <= self.buffer_size,
            f"rl.buffer_size={self.buffer_size!r}: must be >= "
            f"rl.batch_size={self.batch_size} (a batch is drawn from the buffer)",
        )
        _require(
            self.policy_delay <= self.updates_per_epoch,
            f"rl.policy_delay={self.policy_delay!r}: must be <= "
            f"rl.updates_per_epoch={self.updates_per_epoch} (the actor updates every "
            f"policy_delay critic updates, at least once an epoch)",
        )

    def split_batches(self):
        return {"rl.trajectories": self.trajectories, "rl.batch_size": self.batch_size}


@dataclasses.dataclass(frozen=True)
class APGParams(Block):
    """Fine-tuning by analytic policy gradients through the world (umpjax/learning/apg.py; not in
    the paper): Adam on the discounted smooth coverage + collision cost, truncated every
    `window` steps, the exported policy the mean of the last `average_epochs` iterates."""

    name: ClassVar[str] = "apg"
    epochs: int = field(100, COUNT)
    trajectories: int = field(16, COUNT)
    window: int = field(25, COUNT)  # steps per truncated window; divides the horizon
    learning_rate: float = field(1e-4, _RATE)
    learning_rate_final: float = field(1e-4, _RATE)  # cosine decay to it when it differs
    max_grad_norm: float = field(1.0, _number(0.0, low_open=True))
    average_epochs: int = field(1, COUNT)
    collision_weight: float = field(1.0, _NONNEGATIVE)
    safe_distance: float = field(0.15, _number(0.0, low_open=True))  # m, > 2R
    temperature: float = field(0.25, _number(0.0, low_open=True))  # m, of the softmin
    # The coverage term: "softmin", each goal's softmin distance to the robots; "assigned",
    # each robot's distance to its goal in the LSAP of the state (eq. 17's d_i).
    coverage_cost: str = field("softmin", _choice(("softmin", "assigned")))
    # Per-step discount of the collision term: 0.99 discounts it like the coverage (eq. 10);
    # 1 weighs every step alike, as Table I counts collisions.
    collision_gamma: float = field(0.99, _FRACTION)
    # Per-step discount of the coverage term (0: the world's γ, as eq. 10 discounts it);
    # 1 weighs the endgame like the start, so robots still idle late are pulled as hard.
    coverage_gamma: float = field(0.0, _FRACTION)
    # Team size of the APG rollouts and of its held-out evaluation (0: the world's): the
    # GNN is size-free, so IL can train small and APG fine-tune at the size evaluated.
    n_agents: int = field(0, _integer(0))
    # Densities of the APG rollouts, comma-separated ('' : the world's): trajectory b of an
    # epoch is drawn at the b-th of them, cyclically, in one compiled program (only the
    # square's side changes); the held-out evaluation stays at the world's density.
    densities: str = field("", lambda name, value: parse_densities(name, value))
    # Team sizes of the APG rollouts, comma-separated ('': apg.n_agents, or the world's):
    # each epoch runs its trajectories at every size in turn, one Adam step per window
    # (each size its own scan of the epoch's compiled program); the held-out evaluation
    # stays at apg.n_agents or the world's N.
    team_sizes: str = field("", lambda name, value: parse_team_sizes(name, value))

    def _check_fields(self):
        _require(
            self.average_epochs <= self.epochs,
            f"apg.average_epochs={self.average_epochs!r}: must be between 1 (export the "
            f"last epoch's parameters) and apg.epochs={self.epochs}",
        )

    def stage_world(self, world: WorldParams) -> WorldParams:
        """The world of the APG rollouts and of its held-out evaluation: `world` at
        `n_agents` robots when it is set."""
        return world.replace(n_agents=self.n_agents) if self.n_agents else world

    def check_world(self, world):
        _require(
            world.horizon % self.window == 0,
            f"apg.window={self.window!r}: must be a positive divisor of the horizon "
            f"T={world.horizon}",
        )
        for n_agents in self.sizes(world):  # each world must be sampleable: WorldParams' error
            sized = world.replace(n_agents=n_agents)
            for density in parse_densities("apg.densities", self.densities):
                sized.replace(density=density)

    def sizes(self, world) -> tuple[int, ...]:
        """The team sizes of the training rollouts, in the order an epoch runs them."""
        return parse_team_sizes("apg.team_sizes", self.team_sizes) or (
            self.stage_world(world).n_agents,
        )

    def split_batches(self):
        return {"apg.trajectories": self.trajectories}


@dataclasses.dataclass(frozen=True)
class RunParams(Block):
    """The run-level fields of a training config."""

    stages: str = field("il", lambda name, value: parse_stages(value))  # 'il', 'il,rl'
    seed: int = field(0, check_seed)
    eval_sims: int = field(10, COUNT)  # paper: 10 simulations after each epoch (Fig. 2)
    eval_seed: int = field(10_000, check_seed)  # held-out: training draws from `seed`
    # Epochs per compiled call; Python logs and checkpoints between chunks.
    epochs_per_chunk: int = field(1, COUNT)
    # The expert re-solves states that the GNN visited: start each warm solve at ε = 0.01 m
    # (see umpjax.policies.policies.lsap_solve); the result is still ε_final-optimal.
    expert_warm_eps_start: float = field(0.01, _number(0.0, low_open=True))
    # Independent seeds seed, seed + 1, ... trained side by side in one compiled program
    # (vmap over a seed axis), each in its own `seed_<seed>` workdir (docs/design.md §19).
    num_seeds: int = field(1, COUNT)

    def _check_fields(self):
        _require(
            self.seed + self.num_seeds <= SEED_LIMIT,
            f"num_seeds={self.num_seeds!r}: seeds {self.seed}..{self.seed + self.num_seeds - 1} "
            f"pass {SEED_LIMIT - 1}, the largest seed",
        )


# Fields that change how often a run logs and checkpoints, not what it computes: a rerun of a
# workdir may change them when asked to (train.py --allow_config_change).
LOGGING_FIELDS = ("epochs_per_chunk",)


def parse_densities(name: str, value) -> tuple[float, ...]:
    """The densities of a comma-separated string ('0.5,1,2'): positive, finite, distinct;
    '' gives ()."""
    items = [s.strip() for s in str(value).split(",")] if str(value).strip() else []
    try:
        densities = tuple(float(s) for s in items)
    except ValueError:
        densities = ()
    _require(
        len(densities) == len(items)
        and all(math.isfinite(d) and d > 0 for d in densities)
        and len(set(densities)) == len(densities),
        f"{name}={value!r}: must be '' or distinct positive numbers, comma-separated "
        f"(e.g. '0.5,1,2')",
    )
    return densities


def parse_team_sizes(name: str, value) -> tuple[int, ...]:
    """The team sizes of a comma-separated string ('20,50,100'): distinct integers >= 1;
    '' gives ()."""
    items = [s.strip() for s in str(value).split(",")] if str(value).strip() else []
    sizes = tuple(int(s) for s in items if s.isdigit())
    _require(
        len(sizes) == len(items) and all(n >= 1 for n in sizes) and len(set(sizes)) == len(sizes),
        f"{name}={value!r}: must be '' or distinct positive integers, comma-separated "
        f"(e.g. '20,50,100')",
    )
    return sizes


def parse_stages(value) -> tuple[str, ...]:
    """'il,rl' -> ('il', 'rl'); ValueError naming the value."""
    names = tuple(s.strip() for s in str(value).split(",") if s.strip())
    allowed = ", ".join(stages.REGISTRY)
    for stage in names:
        _require(
            stage in stages.REGISTRY,
            f"stages={value!r}: unknown stage {stage!r}; "
            f"allowed: {allowed} (comma-separated, in order)",
        )
    _require(bool(names), f"stages={value!r}: name at least one of {allowed}")
    _require(len(set(names)) == len(names), f"stages={value!r}: a stage appears twice")
    for stage in names:
        upstream = stages.REGISTRY[stage].starts_from
        _require(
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
        refuse_unknown("", config, run_fields | {"world", "network", *stages.REGISTRY})
        run = RunParams.from_config({k: config[k] for k in run_fields if k in config})
        for stage in parse_stages(run.stages):
            _require(
                stage in config,
                f"stages={run.stages!r}: the config has no {stage!r} "
                f"block (configs/il_rl.py has every stage's)",
            )
        for block in ("world", "network"):
            _require(block in config, f"{block}: the config has no {block!r} block")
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

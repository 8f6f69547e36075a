"""The whole pipeline: imitation learning, then TD3 fine-tuning (paper §III, §IV).

`python train.py --config=configs/il_rl.py --workdir=runs/il_rl` is the paper's setting;
`--config=configs/il_rl.py:quick` is the CPU variant; `VARIANTS` names them all.
"""

import ml_collections

from umpjax.configs import il
from umpjax.learning import stages


def quick(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    config = il.quick(config)
    # The paper's schedule shape on a shorter clock: 10 epochs of critic only, a 10-epoch
    # ramp, then 20 more, with a faster critic and actor. Plain TD3 at this budget traded
    # the coverage for fewer collisions (actor lr 1e-4: coverage 0.08 within 15 epochs;
    # 1e-5: 0.22 after 40), so the quick actor is anchored to the expert (TD3+BC).
    config.td3.update(
        epochs=40,
        actor_frozen_epochs=10,
        ramp_epochs=10,
        trajectories=8,
        buffer_size=10_000,
        batch_size=16,
        updates_per_epoch=100,
        critic_lr=1e-3,
        critic_lr_final=5e-4,
        actor_lr_final=1e-4,
        bc_weight=1.0,
    )
    return config


def cpu(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """The shipped policy (pretrained/cpu): the quick IL at N = 50 (the GNN is size-free;
    the expert's solves are cheaper, so twice the trajectories fit), then the APG stage
    instead of TD3, with collisions weighed alike at every step, as Table I counts them
    (docs/experiments.md compares the variants)."""
    config = quick(config)
    config.stages = "il,apg"
    config.world.n_agents = 50
    config.il.update(trajectories=32, batch_size=32)
    config.apg.update(
        epochs=200,
        collision_weight=8.0,
        collision_gamma=1.0,
        safe_distance=0.3,
        learning_rate_final=1e-5,
        average_epochs=20,
    )
    return config


def edge(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """`:cpu` with two levers (docs/experiments.md): the edge-conditioned shift
    (`network.aggregation="edge"`: each message a function of its sender's offset, so a
    robot can place what its neighbours report) and APG's assigned cost (each robot's
    distance to its LSAP goal instead of each goal's softmin distance)."""
    config = cpu(config)
    config.network.aggregation = "edge"
    config.apg.coverage_cost = "assigned"
    return config


def wide(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """`:edge` at twice the width (docs/experiments.md): 128 features a layer and MLP heads
    of 256, in 2.7 times the time. Its IL stage scores 0.723 at seeds 0 and 1 (paired
    +0.015 and +0.026 over `:edge`'s), its APG stage 0.760 and 0.761 with 0.00 and 0.04
    collisions (+0.012 and +0.018 over `:edge`'s on the same machine): the paper's GNN rows."""
    config = edge(config)
    config.network.update(features=128, mlp_features=256)
    return config


def free(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """`:wide` whose robots observe the k nearest goals that no other robot holds
    (`world.goal_sensing="free"`, docs/design.md §4) instead of the k nearest: a robot
    whose nearest goals are all taken sees the free goal beyond them. N < 1000."""
    config = wide(config)
    config.world.goal_sensing = "free"
    return config


def shield(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """`:free` acting through the safety shield (`network.shield_margin`, docs/design.md
    §8: no robot closes on an observed robot beyond 2R + 1 cm), so APG's collision hinge
    is weighed 1 instead of 8 and the coverage takes the weight it gave. pretrained/free
    is this config's seed 1 (1 h 19 min on one core; its model card)."""
    config = free(config)
    config.network.shield_margin = 0.01
    config.apg.collision_weight = 1.0
    return config


def fast(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """`:shield` on a short clock: 20 IL epochs (the mean of the last 7) and 40 APG epochs
    (the mean of the last 10) instead of 70 and 200. Table I 0.775 and 0.776 at seeds 0
    and 1, no collision (paired +0.015 and +0.016 over `:wide`'s APG), 12 min 48 s and
    12 min 58 s on both cores from `python train.py` to the export
    (docs/experiments.md#time-to-a-policy); `make demo` trains it."""
    config = shield(config)
    config.il.update(epochs=20, average_epochs=7)
    config.apg.update(epochs=40, average_epochs=10)
    return config


def td3(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """The paper's pipeline, IL then TD3, on a CPU: `:shield`'s IL, then the quick TD3+BC
    block through the shield for 100 epochs with an n-step target (`td3.n_step=20`: the
    critic sees 20 rewards before it bootstraps, so its Q reaches the returns within the
    run) and a light anchor to the expert (`td3.bc_weight=0.2`, TD3+BC's α = 5).
    From `:shield`'s IL policies of seeds 0 and 1, TD3 scores 0.784 at both seeds with no
    collision, +0.028 and +0.025 over its IL, paired (41 min a seed on one core;
    docs/experiments.md#td3-the-papers-schedule). pretrained/td3 is seed 1."""
    config = shield(config)
    config.stages = "il,td3"
    config.td3.update(epochs=100, n_step=20, bc_weight=0.2)
    return config


# get_config's variants besides the default (''), each a function of the default config.
VARIANTS = {
    "quick": quick,
    "cpu": cpu,
    "edge": edge,
    "wide": wide,
    "free": free,
    "shield": shield,
    "fast": fast,
    "td3": td3,
}


def get_config(variant: str | None = None) -> ml_collections.ConfigDict:
    config = il.get_config()
    config.stages = "il,td3"
    # Every other registered stage's block at its defaults: the paper's TD3 settings
    # (`TD3Params`), APG's (`APGParams`); the fields are documented there.
    for name, spec in stages.REGISTRY.items():
        if name not in config:
            config[name] = ml_collections.ConfigDict(spec.params().to_config_dict())
    if variant in (None, ""):
        return config
    if variant not in VARIANTS:
        raise ValueError(
            f"variant={variant!r}: configs/il_rl.py knows '', {', '.join(map(repr, VARIANTS))}"
        )
    return VARIANTS[variant](config)

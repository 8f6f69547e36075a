"""Imitation learning of the LSAP expert (paper §III-B, §IV-A).

`python train.py --config=configs/il.py --workdir=runs/il` is the paper's setting;
`--config=configs/il.py:quick` is the CPU variant that trains in minutes.
"""

import dataclasses

import ml_collections

from umpjax.learning.hparams import RunParams
from umpjax.learning.imitation.params import ILParams
from umpjax.policies.network_params import NetworkParams
from umpjax.sim.world import WorldParams


def world_config() -> ml_collections.ConfigDict:
    """The world of docs/design.md §3 (`WorldParams`): N=100 robots at density 1 (w=10),
    T=200 steps of 0.1 s, k=3."""
    return ml_collections.ConfigDict(dataclasses.asdict(WorldParams()))


def network_config() -> ml_collections.ConfigDict:
    """Paper §IV-A (`NetworkParams`): L=5 layers, K=3 filter taps, F=128, L_MLP=3, G=256."""
    return ml_collections.ConfigDict(NetworkParams().to_config_dict())


def il_config() -> ml_collections.ConfigDict:
    """The paper's IL settings (`ILParams`; the fields are documented there)."""
    return ml_collections.ConfigDict(ILParams().to_config_dict())


def quick(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """CPU variant: a smaller network and fewer, shorter trajectories of the same world."""
    config.network.update(features=64, num_layers=4, mlp_layers=2, mlp_features=128)
    config.il.update(
        epochs=70,
        trajectories=16,
        buffer_size=20_000,
        batch_size=16,
        updates_per_epoch=250,
        learning_rate=1e-3,
        learning_rate_final=1e-5,
        # Without it the policy copies its observed velocity: at t = 0
        # (velocity 0) it started at half speed, mean cosine 0.5 with
        # the expert's direction (docs/experiments.md, imitation learning).
        action_noise=0.15,
        velocity_dropout=0.1,
        # Averaging epochs 53, 63 and 70 of one run gave 0.654 on the 50
        # Table I simulations; the last epoch alone 0.646 (docs/experiments.md).
        average_epochs=20,
        # Same states, about 1 s less per epoch on 2 cores than 16 at once.
        rollout_group=8,
    )
    config.eval_sims = 8
    config.epochs_per_chunk = 5
    return config


# get_config's variants besides the default (''), each a function of the default config.
VARIANTS = {"quick": quick}


def get_config(variant: str | None = None) -> ml_collections.ConfigDict:
    # The run-level fields (`RunParams`: stages, seed, eval_sims, ...).
    config = ml_collections.ConfigDict(RunParams().to_config_dict())
    config.world = world_config()
    config.network = network_config()
    config.il = il_config()
    if variant in (None, ""):
        return config
    if variant not in VARIANTS:
        raise ValueError(f"variant={variant!r}: configs/il.py knows '', 'quick'")
    return VARIANTS[variant](config)

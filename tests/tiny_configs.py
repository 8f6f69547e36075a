"""The smallest configs that still exercise every code path (compile time dominates)."""

from umpjax.configs import il_rl


def tiny_config():
    config = il_rl.get_config()
    config.world.update(n_agents=6, density=1.0, horizon=8)
    config.network.update(features=8, filter_taps=2, num_layers=1, mlp_layers=1, mlp_features=8)
    config.il.update(
        epochs=2,
        trajectories=2,
        buffer_size=64,
        batch_size=4,
        updates_per_epoch=3,
        learning_rate=3e-3,
        learning_rate_final=3e-3,
        average_epochs=2,
    )
    config.td3.update(
        epochs=2,
        actor_frozen_epochs=0,
        ramp_epochs=1,
        trajectories=2,
        buffer_size=64,
        batch_size=4,
        updates_per_epoch=2,
        actor_lr_final=1e-3,
        critic_lr=1e-3,
        critic_lr_final=1e-3,
    )
    config.apg.update(epochs=2, trajectories=2, window=4)
    config.eval_sims = 2
    config.epochs_per_chunk = 1
    return config


def get_config():
    """`tiny_config` for the command line: `train.py --config=tests/tiny_configs.py`."""
    return tiny_config()

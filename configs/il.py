"""Imitation learning of the LSAP expert (paper §III-B, §IV-A).

`python train.py --config=configs/il.py --workdir=runs/il` is the paper's setting;
`--config=configs/il.py:quick` is the CPU variant that trains in minutes.
"""

import ml_collections


def world_config() -> ml_collections.ConfigDict:
    """The world of docs/design.md §3: N=100 robots at density 1 (w=10), T=200 steps of
    0.1 s, k=3."""
    return ml_collections.ConfigDict(dict(
        n_agents=100, density=1.0, radius=0.05, min_separation=0.2, dt=0.1, max_speed=0.5,
        horizon=200, k=3, coverage_radius=0.2, gamma=0.99))


def network_config() -> ml_collections.ConfigDict:
    """Paper §IV-A: L=5 layers, K=3 filter taps, F=128, L_MLP=3, G=256."""
    return ml_collections.ConfigDict(dict(
        features=128, filter_taps=3, num_layers=5, mlp_layers=3, mlp_features=256))


def il_config() -> ml_collections.ConfigDict:
    """AdamW lr 5e-4, weight decay 1e-8, batch 512 states, 161 epochs of 100 trajectories,
    a buffer of 100,000 states; β(epoch) = 0.5·0.99^epoch (authors' code)."""
    return ml_collections.ConfigDict(dict(
        epochs=161, trajectories=100, buffer_size=100_000, batch_size=512,
        updates_per_epoch=40, learning_rate=5e-4, learning_rate_final=5e-4,
        weight_decay=1e-8, expert_prob=0.5, expert_decay=0.99,
        # σ of the noise on the driver's applied action (DART); 0 in the paper.
        action_noise=0.0,
        # Fraction of the sampled states whose observed velocity is zeroed; 0 in the paper.
        velocity_dropout=0.0,
        # The exported policy averages the parameters after each of the last this many
        # epochs (stochastic weight averaging); 1 in the paper: the last epoch's.
        average_epochs=1,
        # Trajectories rolled out per batch, batches one after the other (0: all at once).
        rollout_group=0))


def quick(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """CPU variant: a smaller network and fewer, shorter trajectories of the same world."""
    config.network.update(features=64, num_layers=4, mlp_layers=2, mlp_features=128)
    config.il.update(epochs=70, trajectories=16, buffer_size=20_000, batch_size=16,
                     updates_per_epoch=250, learning_rate=1e-3, learning_rate_final=1e-5,
                     # Without it the policy copies its observed velocity: at t = 0
                     # (velocity 0) it started at half speed, mean cosine 0.5 with
                     # the expert's direction (README, "Imitation learning").
                     action_noise=0.15, velocity_dropout=0.1,
                     # Averaging epochs 53, 63 and 70 of one run gave 0.654 on the 50
                     # Table I simulations; the last epoch alone 0.646 (README).
                     average_epochs=20,
                     # Same states, about 1 s less per epoch on 2 cores than 16 at once.
                     rollout_group=8)
    config.eval_sims = 8
    config.epochs_per_chunk = 5
    return config


def get_config(variant: str | None = None) -> ml_collections.ConfigDict:
    config = ml_collections.ConfigDict()
    config.stages = "il"
    config.seed = 0
    config.world = world_config()
    config.network = network_config()
    config.il = il_config()
    config.eval_sims = 10  # paper: 10 simulations after each epoch (Fig. 2)
    config.eval_seed = 10_000  # held-out: training draws from config.seed
    config.epochs_per_chunk = 1
    # The expert re-solves states that the GNN visited: start each warm solve at ε = 0.01 m
    # (see umpjax.policies.lsap_solve); the result is still ε_final-optimal.
    config.expert_warm_eps_start = 0.01
    if variant == "quick":
        return quick(config)
    if variant not in (None, ""):
        raise ValueError(f"variant={variant!r}: configs/il.py knows '' and 'quick'")
    return config

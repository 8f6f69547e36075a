"""The whole pipeline: imitation learning, then TD3 fine-tuning (paper §III, §IV).

`python train.py --config=configs/il_rl.py --workdir=runs/il_rl` is the paper's setting;
`--config=configs/il_rl.py:quick` is the CPU variant.
"""

import ml_collections

from configs import il


def rl_config() -> ml_collections.ConfigDict:
    """§IV-B: actor frozen for 100 epochs (critic lr 1e-4), then 50 epochs of linear ramp to
    actor 1e-5 / critic 5e-5, constant to epoch 500; α=30, β=0.1 (eq. 17); TD3 with
    τ=0.005, policy delay 2, γ=0.99; the rest as in IL (AdamW, weight decay 1e-8, batch
    512, 100 trajectories per epoch, buffer 100,000). Noise scales (unspecified in the
    paper) are TD3's defaults relative to u_max."""
    return ml_collections.ConfigDict(dict(
        epochs=500, actor_frozen_epochs=100, ramp_epochs=50,
        critic_lr=1e-4, critic_lr_final=5e-5, actor_lr_final=1e-5,
        trajectories=100, buffer_size=100_000, batch_size=512, updates_per_epoch=40,
        weight_decay=1e-8, alpha=30.0, beta=0.1, gamma=0.99, tau=0.005, policy_delay=2,
        # TD3 (Fujimoto et al.): exploration σ = 0.1·a_max, target smoothing σ = 0.2·a_max
        # clipped at 0.5·a_max, with a_max = u_max = 0.5 m/s.
        explore_noise=0.05, target_noise=0.1, target_noise_clip=0.25,
        # 0: the paper's plain TD3 actor objective; > 0: TD3+BC (see umpjax/td3.py).
        bc_weight=0.0))


def apg_config() -> ml_collections.ConfigDict:
    """Fine-tuning by analytic policy gradients through the world (umpjax/apg.py; not in the
    paper): Adam on the discounted smooth coverage + collision cost, truncated every
    `window` steps."""
    return ml_collections.ConfigDict(dict(
        epochs=100, trajectories=16, window=25, learning_rate=1e-4, learning_rate_final=1e-4,
        max_grad_norm=1.0, average_epochs=1, collision_weight=1.0, safe_distance=0.15,
        temperature=0.25))


def quick(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    config = il.quick(config)
    # The paper's schedule shape on a shorter clock: 10 epochs of critic only, a 10-epoch
    # ramp, then 20 more, with a faster critic and actor. Plain TD3 at this budget traded
    # the coverage for fewer collisions (actor lr 1e-4: coverage 0.08 within 15 epochs;
    # 1e-5: 0.22 after 40), so the quick actor is anchored to the expert (TD3+BC).
    config.rl.update(epochs=40, actor_frozen_epochs=10, ramp_epochs=10, trajectories=8,
                     buffer_size=10_000, batch_size=16, updates_per_epoch=100,
                     critic_lr=1e-3, critic_lr_final=5e-4, actor_lr_final=1e-4,
                     bc_weight=1.0)
    return config


def cpu(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """The shipped policy (pretrained/cpu): the quick IL at N = 50 (the GNN is size-free;
    the expert's solves are cheaper, so twice the trajectories fit), then the APG stage
    instead of TD3 (docs/experiments.md compares them)."""
    config = quick(config)
    config.stages = "il,apg"
    config.world.n_agents = 50
    config.il.update(trajectories=32, batch_size=32)
    config.apg.update(epochs=100, collision_weight=3.0, learning_rate_final=1e-5,
                      average_epochs=20)
    return config


def get_config(variant: str | None = None) -> ml_collections.ConfigDict:
    config = il.get_config()
    config.stages = "il,rl"
    config.rl = rl_config()
    config.apg = apg_config()
    if variant == "quick":
        return quick(config)
    if variant == "cpu":
        return cpu(config)
    if variant not in (None, ""):
        raise ValueError(f"variant={variant!r}: configs/il_rl.py knows '', 'quick' and 'cpu'")
    return config

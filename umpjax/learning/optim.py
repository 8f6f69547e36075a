"""What the IL and APG learners share about their parameters over the epochs: the cosine
decay of the learning rate and the tail average of the iterates that a stage exports."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax


def cosine_schedule(initial: float, final: float, steps: int) -> float | optax.Schedule:
    """`initial` throughout when `final` equals it, else a cosine decay to `final` over
    `steps` updates (a small network's late updates then refine rather than jitter)."""
    if final == initial:
        return initial
    return optax.cosine_decay_schedule(initial, steps, alpha=final / initial)


def tail_average(average, params, epoch, epochs: int, average_epochs: int):
    """Running mean of the end-of-epoch `params` over the last `average_epochs` of `epochs`
    epochs (stochastic weight averaging, Izmailov et al. 2018); before that window it is
    `params` itself. `epoch`: epochs completed, this one included (1-based)."""
    k = epoch - (epochs - average_epochs)  # 1 on the window's first epoch
    return jax.tree.map(
        lambda a, p: jnp.where(k <= 1, p, a + (p - a) / jnp.asarray(k, p.dtype)), average, params
    )

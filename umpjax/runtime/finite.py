"""Finite checks of pytrees: training stops at the first NaN or Inf, evaluation refuses a
policy holding one (a NaN policy otherwise scores as a plausible, motionless one)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def nonfinite_leaves(tree) -> list[str]:
    """Paths ('actor_params/params/layer_0/kernel') of the floating leaves of `tree` that
    hold a NaN or an Inf, in tree order."""
    floating = [
        (path, leaf)
        for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]
        if jnp.issubdtype(jnp.result_type(leaf), jnp.floating)
    ]
    finite = jax.device_get([jnp.all(jnp.isfinite(leaf)) for _, leaf in floating])
    return [_path(path) for (path, _), ok in zip(floating, finite) if not ok]


def first_nonfinite_epoch(metrics: dict) -> tuple[int, str, float] | None:
    """(index, name, value) of the first epoch of a chunk's metrics (name -> (epochs,))
    where some metric is not finite, or None."""
    names = sorted(metrics)
    table = np.stack([np.asarray(metrics[name], np.float64) for name in names], axis=1)
    bad = ~np.isfinite(table)
    if not bad.any():
        return None
    epoch, column = np.argwhere(bad)[0]
    return int(epoch), names[column], float(table[epoch, column])


def _path(path) -> str:
    return "/".join(str(getattr(k, "key", getattr(k, "name", getattr(k, "idx", k)))) for k in path)

"""Every device of the run as one 1-D mesh, and the shardings the learners and evaluation use.

The mesh spans `jax.devices()`: the local accelerators of one process, or every process's
after `jax.distributed.initialize` (`umpjax.runtime.meeting.initialize`, which joins the
processes of a multi-host run first). Its one axis, `"data"`, splits batches — the
simulations of an evaluation cell, the trajectories a learner collects, the states of an
update's batch — while parameters, optimizer states and replay buffers are replicated. The
programs stay those of one device: `split` only constrains where XLA keeps a batch
(`jax.lax.with_sharding_constraint`), so every value means the same and gradients over a
split batch are reduced by XLA; only the order of float sums may differ. With one device
`split` and `replicate` are the identity, `replicated` places arrays on the one-device
mesh, and the compiled programs are unchanged (docs/design.md §19).
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "data"


def is_writer() -> bool:
    """Whether this process writes the run's files (configs, logs, tables, figures): only
    process 0 does. Checkpoints are written by all processes together (orbax)."""
    return jax.process_index() == 0


def count() -> int:
    return jax.device_count()


def mesh() -> Mesh:
    return Mesh(np.array(jax.devices()), (AXIS,))


def check_split(name: str, size: int) -> None:
    """ValueError in one line if a batch of `size` (the config field `name`) does not split
    evenly over the devices."""
    if size % count():
        raise ValueError(
            f"{name}={size}: does not split over {count()} devices; use a multiple of {count()}"
        )


def round_up(size: int) -> int:
    """The smallest multiple of the device count that is >= `size`."""
    return -(-size // count()) * count()


def _constrain(tree, spec: PartitionSpec):
    if count() == 1:
        return tree
    sharding = NamedSharding(mesh(), spec)
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, sharding), tree)


def split(tree, axis: int = 0):
    """Inside jit: every leaf of `tree` split over the devices along `axis`."""
    return _constrain(tree, PartitionSpec(*(None,) * axis, AXIS))


def replicate(tree):
    """Inside jit: every leaf of `tree` whole on every device."""
    return _constrain(tree, PartitionSpec())


def replicated(tree):
    """Outside jit: `tree` placed whole on every device (arrays), or to be restored so
    (`jax.ShapeDtypeStruct`s: a checkpoint written on other devices restores onto these).
    Arrays are placed on the mesh with one device too: a restored checkpoint comes back
    placed so, and a jitted call given some leaves placed and some not would compile
    again at its next call, when all come back placed."""
    sharding = NamedSharding(mesh(), PartitionSpec())

    def place(x):
        if isinstance(x, jax.ShapeDtypeStruct):
            return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)
        return jax.device_put(x, sharding)

    return jax.tree.map(place, tree)

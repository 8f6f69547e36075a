"""Replay ring buffer held in JAX arrays (pure functional; jit / ``lax.scan`` friendly).

The stored *item* is any pytree of arrays (the caller decides, e.g.
``{"observations": (N, 14), "senders": (N·k,), "receivers": (N·k,), "actions": (N, 2)}``).
The buffer stores every leaf with an extra leading ``capacity`` axis.

    state = buffer.init(example_item, capacity)          # zeros, size 0
    state = buffer.add_batch(state, items)               # items: leaves (B, ...)
    batch = buffer.sample(state, key, batch_size)        # leaves (batch_size, ...)

* ``add_batch`` writes the ``B`` items at ring positions ``pos, pos+1, …`` (mod
  ``capacity``), overwriting the oldest entries once full. ``B`` is static (from the
  leaf shapes). If ``B > capacity`` only the last ``capacity`` items are written (what a
  sequential write would leave behind).
* ``sample`` draws uniformly, with replacement, among the filled slots ``[0, size)``, so
  it is valid before the buffer is full. On an empty buffer it returns slot 0 (zeros);
  check ``size(state) > 0`` if that matters.
* ``capacity`` is static (the leading dimension of the storage), ``insert_pos`` and
  ``size`` are traced int32 scalars, so the state can be a ``lax.scan`` carry.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp

PyTree = Any


@flax.struct.dataclass
class BufferState:
    """Ring-buffer state.

    Attributes:
      data: the item pytree with every leaf of shape ``(capacity, *item_leaf_shape)``.
      insert_pos: int32 scalar, the slot the next item goes to.
      size: int32 scalar, the number of filled slots (``≤ capacity``).
    """

    data: PyTree
    insert_pos: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        """Static number of slots."""
        return jax.tree_util.tree_leaves(self.data)[0].shape[0]


def init(example_item: PyTree, capacity: int) -> BufferState:
    """Empty buffer for items shaped like ``example_item`` (a single item, no batch dim).

    Only shapes and dtypes of ``example_item`` are used (arrays or ``ShapeDtypeStruct``).
    """
    capacity = int(capacity)
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    leaves = jax.tree_util.tree_leaves(example_item)
    if not leaves:
        raise ValueError("example_item must contain at least one array")

    def empty(x):
        dtype = x.dtype if hasattr(x, "dtype") else jnp.asarray(x).dtype
        return jnp.zeros((capacity, *jnp.shape(x)), dtype=dtype)

    data = jax.tree_util.tree_map(empty, example_item)
    return BufferState(
        data=data, insert_pos=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32)
    )


def _batch_size(items: PyTree) -> int:
    sizes = {jnp.shape(x)[0] for x in jax.tree_util.tree_leaves(items)}
    if len(sizes) != 1:
        raise ValueError(f"all leaves of items need the same leading batch size, got {sizes}")
    return sizes.pop()


def add_batch(state: BufferState, items: PyTree) -> BufferState:
    """Write ``items`` (leaves ``(B, *item_shape)``) at the ring position, with wraparound.

    ``items`` must have the same tree structure and per-item shapes as the stored data.
    """
    capacity = state.capacity
    b = _batch_size(items)
    if jax.tree_util.tree_structure(items) != jax.tree_util.tree_structure(state.data):
        raise ValueError("items do not match the buffer's tree structure")
    start = state.insert_pos
    if b > capacity:  # only the last `capacity` items survive a sequential write
        drop = b - capacity
        items = jax.tree_util.tree_map(lambda x: x[drop:], items)
        start = (start + drop) % capacity
        written = capacity
    else:
        written = b
    idx = (start + jnp.arange(written, dtype=jnp.int32)) % capacity  # distinct slots

    def write(store, x):
        if store.shape[1:] != x.shape[1:]:
            raise ValueError(f"item shape {x.shape[1:]} != stored {store.shape[1:]}")
        return store.at[idx].set(x.astype(store.dtype), unique_indices=True)

    data = jax.tree_util.tree_map(write, state.data, items)
    return state.replace(
        data=data,
        insert_pos=((state.insert_pos + b) % capacity).astype(jnp.int32),
        size=jnp.minimum(state.size + b, capacity).astype(jnp.int32),
    )


def sample(state: BufferState, key: jax.Array, batch_size: int) -> PyTree:
    """``batch_size`` items drawn uniformly (with replacement) from the filled slots.

    Returns the item pytree with leaves ``(batch_size, *item_shape)``.
    """
    idx = sample_indices(state, key, batch_size)
    return jax.tree_util.tree_map(lambda x: x[idx], state.data)


def sample_indices(state: BufferState, key: jax.Array, batch_size: int) -> jax.Array:
    """The slot indices ``sample`` uses: ``(batch_size,)`` int32 uniform in ``[0, size)``."""
    return jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1), dtype=jnp.int32)


def size(state: BufferState) -> jax.Array:
    """Number of filled slots (int32 scalar)."""
    return state.size


def capacity(state: BufferState) -> int:
    """Static number of slots."""
    return state.capacity

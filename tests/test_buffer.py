"""Tests for umpjax.learning.buffer."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from umpjax.learning import buffer


def item_batch(start, b, n=4):
    """Items whose every leaf encodes its global index (so rows can be traced)."""
    ids = start + jnp.arange(b, dtype=jnp.int32)
    return {
        "id": ids,
        "obs": jnp.broadcast_to(ids[:, None, None].astype(jnp.float32), (b, n, 3)),
        "graph": {"senders": jnp.broadcast_to(ids[:, None], (b, 2 * n))},
    }


EXAMPLE = jax.tree.map(lambda x: x[0], item_batch(0, 1))


def test_init_shapes_and_empty():
    st = buffer.init(EXAMPLE, 7)
    assert buffer.capacity(st) == 7 and int(buffer.size(st)) == 0
    assert st.data["obs"].shape == (7, 4, 3) and st.data["obs"].dtype == jnp.float32
    assert st.data["graph"]["senders"].shape == (7, 8) and st.data["id"].dtype == jnp.int32
    with pytest.raises(ValueError):
        buffer.init(EXAMPLE, 0)


def test_wraparound_order():
    add = jax.jit(buffer.add_batch)
    st = buffer.init(EXAMPLE, 5)
    st = add(st, item_batch(0, 3))
    np.testing.assert_array_equal(st.data["id"], [0, 1, 2, 0, 0])
    assert int(st.size) == 3 and int(st.insert_pos) == 3
    st = add(st, item_batch(3, 3))
    np.testing.assert_array_equal(st.data["id"], [5, 1, 2, 3, 4])
    assert int(st.size) == 5 and int(st.insert_pos) == 1
    st = add(st, item_batch(6, 3))
    np.testing.assert_array_equal(st.data["id"], [5, 6, 7, 8, 4])
    assert int(st.size) == 5 and int(st.insert_pos) == 4
    # all leaves of a slot stay consistent
    np.testing.assert_array_equal(st.data["obs"][:, 0, 0], st.data["id"])
    np.testing.assert_array_equal(st.data["graph"]["senders"][:, 0], st.data["id"])


def test_batch_equal_and_larger_than_capacity():
    add = jax.jit(buffer.add_batch)
    st = buffer.init(EXAMPLE, 4)
    st = add(st, item_batch(0, 1))
    st = add(st, item_batch(1, 4))  # B == capacity, starting at slot 1
    np.testing.assert_array_equal(st.data["id"], [4, 1, 2, 3])
    assert int(st.insert_pos) == 1 and int(st.size) == 4
    st = add(st, item_batch(5, 6))  # B > capacity: last 4 items survive
    # sequential writes of ids 5..10 starting at slot 1 -> slots hold [8, 9, 10, 7]
    np.testing.assert_array_equal(st.data["id"], [8, 9, 10, 7])
    assert int(st.insert_pos) == (1 + 6) % 4 and int(st.size) == 4


def test_sample_only_filled():
    st = buffer.init(EXAMPLE, 10)
    st = buffer.add_batch(st, item_batch(1, 3))  # ids 1, 2, 3; slots 3..9 hold zeros
    batch = jax.jit(buffer.sample, static_argnums=2)(st, jax.random.PRNGKey(0), 500)
    ids = np.asarray(batch["id"])
    assert ids.shape == (500,) and batch["obs"].shape == (500, 4, 3)
    assert set(ids.tolist()) == {1, 2, 3}
    np.testing.assert_array_equal(batch["obs"][:, 0, 0], ids)
    # roughly uniform
    counts = np.bincount(ids, minlength=4)[1:]
    assert counts.min() > 120


def test_works_inside_scan():
    cap, b = 6, 4

    @jax.jit
    def run(key):
        def step(carry, t):
            st, key = carry
            st = buffer.add_batch(st, item_batch(t * b, b))
            key, sub = jax.random.split(key)
            sampled = buffer.sample(st, sub, 16)
            return (st, key), (sampled["id"], buffer.size(st))

        init = buffer.init(EXAMPLE, cap)
        return jax.lax.scan(step, (init, key), jnp.arange(5))

    (st, _), (ids, sizes) = run(jax.random.PRNGKey(1))
    np.testing.assert_array_equal(sizes, [4, 6, 6, 6, 6])
    # after step t the buffer holds the last min(cap, 4(t+1)) ids
    for t in range(5):
        total = b * (t + 1)
        valid = set(range(max(0, total - cap), total))
        assert set(np.asarray(ids[t]).tolist()) <= valid
    np.testing.assert_array_equal(np.sort(st.data["id"]), np.arange(14, 20))
    assert int(st.insert_pos) == 20 % cap

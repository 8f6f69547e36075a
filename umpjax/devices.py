"""Every device of the run as one 1-D mesh, and the shardings the learners and evaluation use.

The mesh spans `jax.devices()`: the local accelerators of one process, or every process's
after `jax.distributed.initialize`. Its one axis, `"data"`, splits batches — the
simulations of an evaluation cell, the trajectories a learner collects, the states of an
update's batch — while parameters, optimizer states and replay buffers are replicated. The
programs stay those of one device: `split` only constrains where XLA keeps a batch
(`jax.lax.with_sharding_constraint`), so every value means the same and gradients over a
split batch are reduced by XLA; only the order of float sums may differ. With one device
`split` and `replicate` are the identity, `replicated` places arrays on the one-device
mesh, and the compiled programs are unchanged (docs/design.md §19).
"""

from __future__ import annotations

import socket
import time

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "data"


def initialize(
    coordinator_address: str = "",
    num_processes: int = 1,
    process_id: int = 0,
    timeout_s: int = 300,
) -> None:
    """Joins the `num_processes` processes of a multi-host run (`jax.distributed`), each
    started with the same command and its own `process_id`, all reaching the coordinator
    (process 0's `host:port`) within `timeout_s`; nothing when `coordinator_address` is
    empty. ValueError in one line on a bad value or a coordinator that never answered."""
    if not coordinator_address:
        if num_processes != 1:
            raise ValueError(
                f"num_processes={num_processes}: a multi-process run needs "
                f"--coordinator_address=HOST:PORT (or JAX_COORDINATOR_ADDRESS)"
            )
        return
    if num_processes < 1 or not 0 <= process_id < num_processes:
        raise ValueError(
            f"process_id={process_id}, num_processes={num_processes}: need "
            f"num_processes >= 1 and 0 <= process_id < num_processes"
        )
    if timeout_s < 1:
        raise ValueError(f"distributed_timeout={timeout_s}: must be an integer >= 1 (seconds)")
    host, _, port = coordinator_address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"coordinator_address={coordinator_address!r}: must be HOST:PORT")
    # jaxlib aborts the whole process when it cannot reach the coordinator: find out first.
    if process_id != 0 and not _reachable(host, int(port), timeout_s):
        raise ValueError(
            f"coordinator_address={coordinator_address}: no coordinator answered process "
            f"{process_id} of {num_processes} within {timeout_s} s; start process 0 there, "
            f"or check the address and port"
        )
    if process_id == 0:  # jaxlib raises 27 lines when it cannot serve there
        in_use = _bind_failure(int(port))
        if in_use:
            raise ValueError(
                f"coordinator_address={coordinator_address}: process 0 cannot serve on port "
                f"{port} ({in_use}); pick a free port for every process"
            )
    jax.distributed.initialize(
        coordinator_address, num_processes, process_id, initialization_timeout=timeout_s
    )


def _bind_failure(port: int) -> str | None:
    """Why this machine cannot listen on `port` (in use, not allowed), or None."""
    with socket.socket(socket.AF_INET6 if socket.has_ipv6 else socket.AF_INET) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(("", port))
        except OSError as error:
            return error.strerror or str(error)
    return None


def _reachable(host: str, port: int, timeout_s: float) -> bool:
    """Whether a TCP connection to host:port opens within `timeout_s`, retrying."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection((host, port), timeout=1.0).close()
            return True
        except OSError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.2)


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

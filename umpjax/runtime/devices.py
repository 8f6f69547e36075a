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

import contextlib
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
    # jaxlib aborts the whole interpreter when the processes do not all meet: meet first.
    rendezvous(host, int(port), num_processes, process_id, timeout_s)
    jax.distributed.initialize(
        coordinator_address, num_processes, process_id, initialization_timeout=timeout_s
    )


HELLO = "umpjax-distributed"  # a process's first line: HELLO num_processes process_id


def rendezvous(host: str, port: int, num_processes: int, process_id: int, timeout_s: float):
    """Meets every process of the run on process 0's `host:port` before jax.distributed
    does, so that whatever would make jaxlib abort is one ValueError line within
    `timeout_s` on each process: process 0 listens there until each other process has said
    hello with the same `num_processes` and its own id, answers "ok" to all, and closes
    before jax's coordinator opens the port. Refused: a port process 0 cannot listen on,
    a process missing at the deadline, another num_processes or a repeated id, something
    else listening on the port. (A process that dies after the meeting, before
    jax.distributed connects, still aborts the others: jaxlib's own check.)"""
    address = f"coordinator_address={host}:{port}"
    deadline = time.monotonic() + timeout_s
    if process_id == 0:
        _meet_as_coordinator(address, port, num_processes, deadline, timeout_s)
    else:
        _meet_as_peer(address, host, port, num_processes, process_id, deadline, timeout_s)


def _read_line(connection: socket.socket, deadline: float) -> str:
    """The first line `connection` sends before `deadline` ('' if none: closed, silent)."""
    data = b""
    while b"\n" not in data and len(data) < 256:
        connection.settimeout(max(deadline - time.monotonic(), 0.01))
        try:
            chunk = connection.recv(256)
        except OSError:
            break
        if not chunk:
            break
        data += chunk
    return data.split(b"\n", 1)[0].decode(errors="replace").strip() if b"\n" in data else ""


def _meet_as_coordinator(address, port, num_processes, deadline, timeout_s) -> None:
    try:
        server = (
            socket.create_server(("", port), family=socket.AF_INET6, dualstack_ipv6=True)
            if socket.has_dualstack_ipv6()
            else socket.create_server(("", port))
        )
    except OSError as error:
        raise ValueError(
            f"{address}: process 0 cannot serve on port {port} ({error.strerror or error}); "
            f"pick a free port for every process"
        ) from None
    joined: dict[int, socket.socket] = {}
    try:
        with server:
            refusal = _gather(server, joined, num_processes, deadline, timeout_s)
        for connection in joined.values():  # the processes that joined stop too, or go on
            with contextlib.suppress(OSError):
                connection.sendall(
                    f"refused process 0 stopped: {refusal}\n".encode() if refusal else b"ok\n"
                )
        if refusal:
            raise ValueError(f"{address}: {refusal}")
        for connection in joined.values():  # each peer closes first: the port stays free
            _read_line(connection, time.monotonic() + 5)
    finally:
        for connection in joined.values():
            connection.close()


def _gather(server, joined: dict, num_processes: int, deadline: float, timeout_s) -> str | None:
    """Accepts the hellos of processes 1..num_processes-1 into `joined` (id -> connection);
    returns why the run cannot start, or None when all joined."""
    while len(joined) < num_processes - 1:
        server.settimeout(max(deadline - time.monotonic(), 0.01))
        try:
            connection, _ = server.accept()
        except TimeoutError:
            missing = sorted(set(range(1, num_processes)) - set(joined))
            return (
                f"{len(joined)} of the {num_processes - 1} other processes joined process 0 "
                f"within {timeout_s} s (missing process_id {', '.join(map(str, missing))}); "
                f"start each with the same command and its --process_id"
            )
        words = _read_line(connection, min(deadline, time.monotonic() + 5)).split()
        if len(words) != 3 or words[0] != HELLO or not all(w.isdigit() for w in words[1:]):
            connection.close()  # not one of ours (a probe, a stray client)
            continue
        theirs, their_id = int(words[1]), int(words[2])
        refusal = (
            f"process {their_id} has num_processes={theirs}, process 0 has "
            f"num_processes={num_processes}; start every process with the same"
            if theirs != num_processes
            else f"two processes have process_id={their_id}; give each its own"
            if their_id in joined or not 0 < their_id < num_processes
            else None
        )
        if refusal:
            with connection:
                connection.sendall(f"refused {refusal}\n".encode())
            return refusal
        joined[their_id] = connection
    return None


def _meet_as_peer(address, host, port, num_processes, process_id, deadline, timeout_s) -> None:
    while True:
        try:
            connection = socket.create_connection((host, port), timeout=1.0)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise ValueError(
                    f"{address}: no coordinator answered process {process_id} of "
                    f"{num_processes} within {timeout_s} s; start process 0 there, or check "
                    f"the address and port"
                ) from None
            time.sleep(0.2)
    with connection:
        connection.sendall(f"{HELLO} {num_processes} {process_id}\n".encode())
        answer = _read_line(connection, deadline)
    if answer.startswith("refused "):
        raise ValueError(f"{address}: {answer.removeprefix('refused ')}")
    if not answer:
        raise ValueError(
            f"{address}: process {process_id} connected, but no ok came within {timeout_s} s: "
            f"another process is missing, or what listens there is not process 0 of this run"
        )
    if answer != "ok":
        raise ValueError(
            f"{address}: what listens there is not process 0 of this run (it answered "
            f"{answer[:40]!r} within {timeout_s} s, not ok); check the address and port"
        )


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

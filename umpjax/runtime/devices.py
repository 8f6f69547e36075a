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

import atexit
import contextlib
import os
import selectors
import socket
import sys
import threading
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
    empty. ValueError in one line on a bad value or a coordinator that never answered.

    After the meeting (`rendezvous`) each process keeps its connection to process 0 open
    for the whole run (`Lifelines`): a process that stops (killed, crashed, or failed with
    its own one-line error) stops the others with one line naming it, as does a
    jax.distributed start that does not finish within `timeout_s`, instead of jaxlib's
    abort (a C++ stack) or a hang."""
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
    connections = rendezvous(host, int(port), num_processes, process_id, timeout_s)
    lifelines = Lifelines(
        f"coordinator_address={coordinator_address}", num_processes, process_id, connections
    )
    lifelines.start(start_timeout_s=timeout_s)
    global _current
    _current = lifelines
    atexit.register(lifelines.bye)  # after jax's own exit hook, so before it runs
    # jaxlib's own deadline comes after ours: a start that never finishes is our one line.
    jax.distributed.initialize(
        coordinator_address,
        num_processes,
        process_id,
        initialization_timeout=timeout_s + JAX_MARGIN_S,
        heartbeat_timeout_seconds=HEARTBEAT_S,
    )
    lifelines.started()


HELLO = "umpjax-distributed"  # a process's first line: HELLO num_processes process_id
# Seconds jaxlib waits past our own deadline of a start (so that ours speaks first), and
# jax's heartbeat timeout (its default, 100 s: a lifeline closed by the kernel is seen at
# once, one whose host vanished within the keepalive's 25 s, before jaxlib's abort).
JAX_MARGIN_S = 30
HEARTBEAT_S = 100


def rendezvous(
    host: str, port: int, num_processes: int, process_id: int, timeout_s: float
) -> dict[int, socket.socket]:
    """Meets every process of the run on process 0's `host:port` before jax.distributed
    does, so that whatever would make jaxlib abort is one ValueError line within
    `timeout_s` on each process: process 0 listens there until each other process has said
    hello with the same `num_processes` and its own id, answers "ok" to all, and closes
    its listening socket before jax's coordinator opens the port. Refused: a port process 0
    cannot listen on, a process missing at the deadline, another num_processes or a
    repeated id, something else listening on the port.

    Returns the open connections of the meeting, by the other end's process id (process 0:
    one per other process; another process: {0: its connection to process 0}): the
    `Lifelines` of the run."""
    address = f"coordinator_address={host}:{port}"
    deadline = time.monotonic() + timeout_s
    if process_id == 0:
        return _meet_as_coordinator(address, port, num_processes, deadline, timeout_s)
    return {0: _meet_as_peer(address, host, port, num_processes, process_id, deadline, timeout_s)}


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


def _meet_as_coordinator(
    address, port, num_processes, deadline, timeout_s
) -> dict[int, socket.socket]:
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
    except BaseException:
        for connection in joined.values():
            connection.close()
        raise
    return joined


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


def _meet_as_peer(
    address, host, port, num_processes, process_id, deadline, timeout_s
) -> socket.socket:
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
    try:
        connection.sendall(f"{HELLO} {num_processes} {process_id}\n".encode())
        answer = _read_line(connection, deadline)
    except BaseException:
        connection.close()
        raise
    if answer != "ok":
        connection.close()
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
    return connection


class Lifelines:
    """The connections of the meeting, held open for the whole run and watched by a daemon
    thread: the kernel closes a process's connection when it dies however it dies (kill
    -9, a crash, jaxlib's abort), so the other end knows at once. A process that ends says
    how: `bye` at interpreter exit (`bye`: its work is done; it listens on until it exits),
    or `stopped <reason>` (`stop`: its one-line error, an interrupt, a traceback). A
    connection that closes without `bye`, or says `stopped`, stops this process too
    (`on_stop`; by default one line on stderr naming the process and exit status 1 at
    once, `os._exit`: the main thread may be blocked in jaxlib, in a collective waiting for
    the dead process, and a killed run resumes). So does a jax.distributed start not
    `started` within `start_timeout_s`."""

    def __init__(
        self,
        address: str,
        num_processes: int,
        process_id: int,
        connections: dict[int, socket.socket],
        on_stop=None,
    ):
        self.address, self.num_processes, self.process_id = address, num_processes, process_id
        self.connections = dict(connections)
        self.on_stop = on_stop or _die
        self._started = threading.Event()
        self._stopping = threading.Event()  # this process stops: the others' ends are moot

    def start(self, start_timeout_s: float | None = None) -> None:
        for connection in self.connections.values():
            connection.settimeout(5.0)  # a send at exit never holds the exit for long
            _keepalive(connection)
        self._deadline = None if start_timeout_s is None else time.monotonic() + start_timeout_s
        self._start_timeout_s = start_timeout_s
        threading.Thread(target=self._watch, name="umpjax-lifelines", daemon=True).start()

    def started(self) -> None:
        self._started.set()

    def bye(self) -> None:
        """At interpreter exit: `bye` to the others, or, after an uncaught exception (its
        traceback printed, `sys.last_value`), `stop` with it."""
        crash = getattr(sys, "last_value", None)
        if crash is not None:
            self.stop(f"crashed: {type(crash).__name__}: {crash}")
            _exit(1)  # jax's exit would wait for the others, which now stop
        self._send("bye")

    def stop(self, reason: str) -> None:
        """Tells the others that this process stops, and why (one line)."""
        self._stopping.set()
        self._send(f"stopped {' '.join(str(reason).split())[:300]}")

    def _send(self, line: str) -> None:
        for connection in self.connections.values():
            with contextlib.suppress(OSError):
                connection.sendall(f"{line}\n".encode())

    def _name(self, other: int) -> str:
        coordinator = " (the coordinator)" if other == 0 else ""
        return f"process {other} of {self.num_processes}{coordinator}"

    def _watch(self) -> None:
        selector = selectors.DefaultSelector()
        for other, connection in self.connections.items():
            selector.register(connection, selectors.EVENT_READ, (other, bytearray()))
        while selector.get_map():
            wait = 1.0
            if not self._started.is_set() and self._deadline is not None:
                wait = self._deadline - time.monotonic()
                if wait <= 0:
                    return self._stop(
                        f"jax.distributed did not start the {self.num_processes} processes "
                        f"within {self._start_timeout_s:g} s of their meeting (a process "
                        f"stopped, or the network blocks the port); stopping process "
                        f"{self.process_id}"
                    )
            for key, _ in selector.select(timeout=min(wait, 1.0)):
                other, pending = key.data
                try:
                    chunk = key.fileobj.recv(4096)
                except OSError:
                    chunk = b""
                pending += chunk
                if b"\n" in pending:
                    line = pending.split(b"\n", 1)[0].decode(errors="replace").strip()
                    if line == "bye":
                        selector.unregister(key.fileobj)
                        continue
                    return self._stop(
                        f"{self._name(other)} stopped ({line.removeprefix('stopped ')}); "
                        f"stopping process {self.process_id} too: run every process's "
                        f"command again to resume"
                    )
                if not chunk:
                    return self._stop(
                        f"{self._name(other)} stopped (its connection to process "
                        f"{self.process_id} closed before the run ended: killed or "
                        f"crashed, see its output); stopping process {self.process_id} too: "
                        f"run every process's command again to resume"
                    )
        return None

    def _stop(self, why: str) -> None:
        if not self._stopping.is_set():
            self.on_stop(f"error: {self.address}: {why}")


_current: Lifelines | None = None


def stopping(reason: str, status: int) -> None:
    """In a multi-process run: tells the other processes that this one stops (`reason`,
    its one line, already printed), so that they stop too, and exits with `status` at once
    (jax's own exit would wait for the others, and abort when they are gone). Nothing in a
    one-process run."""
    if _current is not None:
        _current.stop(reason)
        _exit(status)


def _exit(status: int) -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(status)


def _die(line: str) -> None:
    """One line on stderr (written to the descriptor: whatever stands in for sys.stderr),
    then exit status 1 at once."""
    with contextlib.suppress(OSError):
        os.write(2, (line + "\n").encode(errors="replace"))
    _exit(1)


def _keepalive(connection: socket.socket) -> None:
    """TCP keepalive probes after 10 s of silence, every 5 s, 3 unanswered close it: a
    vanished host is seen in about 25 s."""
    connection.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
    for name, value in (("TCP_KEEPIDLE", 10), ("TCP_KEEPINTVL", 5), ("TCP_KEEPCNT", 3)):
        if hasattr(socket, name):
            with contextlib.suppress(OSError):
                connection.setsockopt(socket.IPPROTO_TCP, getattr(socket, name), value)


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

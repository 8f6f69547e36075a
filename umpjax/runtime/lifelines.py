"""The lifelines of a multi-process run: the connections of its meeting
(`umpjax.runtime.meeting`), held open for the whole run, so that a process that stops
(killed, crashed, or failed with its own one-line error) stops the others with one line
naming it, instead of jaxlib's abort (a C++ stack) or a hang (docs/design.md §19).

A process stopped so exits at once (`os._exit`: its main thread may be blocked in jaxlib);
what it registered with `cleanup_on_abort` (a workdir's lock, the workdir a failed start
created) is undone first.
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


def watch(address: str, num_processes: int, process_id: int, connections, start_timeout_s):
    """The `Lifelines` of this process's run, watched from now on, saying `bye` at exit."""
    global _current
    _current = Lifelines(address, num_processes, process_id, connections)
    _current.start(start_timeout_s=start_timeout_s)
    atexit.register(_current.bye)  # after jax's own exit hook, so before it runs
    return _current


def stopping(reason: str, status: int) -> None:
    """In a multi-process run: tells the other processes that this one stops (`reason`,
    its one line, already printed), so that they stop too, and exits with `status` at once
    (jax's own exit would wait for the others, and abort when they are gone). Nothing in a
    one-process run."""
    if _current is not None:
        _current.stop(reason)
        _exit(status)


_cleanups: list = []  # what `cleanup_on_abort` blocks running now undo at an abort


@contextlib.contextmanager
def cleanup_on_abort(undo):
    """While the block runs, `undo()` runs first if this process exits at once (`_exit`:
    stopped by its lifelines, or by `stopping`), where the block's own `finally` never
    runs; innermost first, its exceptions ignored."""
    _cleanups.append(undo)
    try:
        yield
    finally:
        _cleanups.remove(undo)


def _exit(status: int) -> None:
    for undo in reversed(list(_cleanups)):
        with contextlib.suppress(Exception):
            undo()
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

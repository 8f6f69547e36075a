"""How the processes of a multi-process run meet before `jax.distributed` starts, and only
they (docs/design.md §19).

jaxlib aborts the whole interpreter (a C++ stack) when the processes do not all meet, so
they meet first (`rendezvous`): process 0 listens on the coordinator's port, on the
coordinator's host (or the bind address given), never on every interface unless asked.
Each connection must prove that it belongs to the run: process 0 greets it with a nonce,
its hello carries an HMAC-SHA256 of the nonce, its num_processes, process_id and a nonce
of its own under the run's key, and process 0 answers with an HMAC of that nonce, so that
neither side sends the secret and neither accepts a replay. The key is derived from
`$UMPJAX_RUN_TOKEN` (or the token of --run_token_file), the same for every process; a run
whose coordinator and bind address are this host's loopback may omit it and uses this
user's key (`user_key`, a file only the user can read). A connection that fails (another
key, garbage, silence, a second process 1, another num_processes) is dropped with one
warning line and the meeting goes on. jax.distributed itself (0.10) offers only the bind
address of its coordinator (default every interface), which `initialize` passes, and no
authentication: its gRPC service takes no credentials.
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import re
import secrets
import selectors
import socket
import sys
import time

import jax

from umpjax.runtime import lifelines, secret

GREETING = "umpjax-meeting 2"  # process 0's first line: GREETING nonce
HELLO = "hello"  # the answer: HELLO num_processes process_id nonce mac
HELLO_S = 5  # seconds a connection has to say hello, while the meeting goes on
MOST_WARNINGS = 20  # dropped connections named, one line each; then one line for the rest
# Seconds jaxlib waits past our own deadline of a start (so that ours speaks first), and
# jax's heartbeat timeout (its default, 100 s: a lifeline closed by the kernel is seen at
# once, one whose host vanished within the keepalive's 25 s, before jaxlib's abort).
JAX_MARGIN_S = 30
HEARTBEAT_S = 100
_NONCE, _MAC = re.compile("[0-9a-f]{32}"), re.compile("[0-9a-f]{64}")


def initialize(
    coordinator_address: str = "",
    num_processes: int = 1,
    process_id: int = 0,
    timeout_s: int = 300,
    *,
    bind_address: str = "",
    token: str | None = None,
) -> None:
    """Joins the `num_processes` processes of a multi-host run (`jax.distributed`), each
    started with the same command and its own `process_id`, all reaching the coordinator
    (process 0's `host:port`) within `timeout_s`; nothing when `coordinator_address` is
    empty. Process 0 listens on `bind_address` (a host; default the coordinator's host;
    `0.0.0.0` or `::` for every interface). `token` (default `$UMPJAX_RUN_TOKEN`) is the
    run's shared secret (`secret.run_key`). ValueError in one line on a bad value or a
    coordinator that never answered.

    After the meeting (`rendezvous`) each process keeps its connection to process 0 open
    for the whole run (`lifelines.Lifelines`)."""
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
    host, port = parse_address(coordinator_address)
    bind_host = bind_host_of(bind_address, port) or host
    key = secret.run_key(token, f"coordinator_address={coordinator_address}", host, bind_host)
    # jaxlib aborts the whole interpreter when the processes do not all meet: meet first.
    connections = rendezvous(host, port, num_processes, process_id, timeout_s, key, bind_host)
    watched = lifelines.watch(
        f"coordinator_address={coordinator_address}",
        num_processes,
        process_id,
        connections,
        start_timeout_s=timeout_s,
    )
    # jaxlib's own deadline comes after ours: a start that never finishes is our one line.
    jax.distributed.initialize(
        coordinator_address,
        num_processes,
        process_id,
        initialization_timeout=timeout_s + JAX_MARGIN_S,
        heartbeat_timeout_seconds=HEARTBEAT_S,
        coordinator_bind_address=f"{f'[{bind_host}]' if ':' in bind_host else bind_host}:{port}",
    )
    watched.started()


def parse_address(text: str) -> tuple[str, int]:
    """(host, port) of `coordinator_address` HOST:PORT ([IPv6]:PORT); ValueError in one
    line unless the port is 1..65535."""
    host, _, port = text.rpartition(":")
    if not host or not port.isascii() or not port.isdigit():
        raise ValueError(f"coordinator_address={text!r}: must be HOST:PORT")
    if not 0 < int(port) < 65536:
        raise ValueError(f"coordinator_address={text!r}: port {port} is not in 1..65535")
    return host.removeprefix("[").removesuffix("]"), int(port)


def bind_host_of(bind_address: str, port: int) -> str:
    """The host of `bind_address` (HOST, or HOST:PORT with the coordinator's port, as
    $JAX_COORDINATOR_BIND_ADDRESS; '' if empty); ValueError in one line on another port."""
    host, colon, theirs = bind_address.rpartition(":")
    if colon and host and theirs.isascii() and theirs.isdigit():
        if host.startswith("[") or ":" not in host:  # not an IPv6 address alone
            if int(theirs) != port:
                raise ValueError(
                    f"coordinator_bind_address={bind_address!r}: port {theirs} is not the "
                    f"coordinator_address's {port}; give the host alone"
                )
            bind_address = host
    return bind_address.removeprefix("[").removesuffix("]")


def rendezvous(
    host: str,
    port: int,
    num_processes: int,
    process_id: int,
    timeout_s: float,
    key: bytes,
    bind_host: str | None = None,
) -> dict[int, socket.socket]:
    """Meets every process of the run on process 0's `host:port` before jax.distributed
    does, so that whatever would make jaxlib abort is one ValueError line within
    `timeout_s` on each process: process 0 listens on `bind_host` (default `host`) until
    each other process has said hello with the same `num_processes`, its own id and the
    run's `key`, answers "ok" to all, and closes its listening socket before jax's
    coordinator opens the port. Refused: a port process 0 cannot listen on, a process
    missing at the deadline, something else listening on the port; a process whose key,
    num_processes or id is not the run's is told so, and the meeting goes on.

    Returns the open connections of the meeting, by the other end's process id (process 0:
    one per other process; another process: {0: its connection to process 0}): the
    lifelines of the run."""
    address = f"coordinator_address={host}:{port}"
    deadline = time.monotonic() + timeout_s
    if process_id == 0:
        meeting = _Meeting(address, num_processes, key)
        return meeting.hold(_serve(address, bind_host or host, port), deadline, timeout_s)
    peer = _Peer(address, num_processes, process_id, key, deadline, timeout_s)
    return {0: peer.meet(host, port)}


def _serve(address: str, host: str, port: int) -> socket.socket:
    """A socket listening on `host:port` (the first of its addresses that binds)."""
    error: OSError | None = None
    try:
        found = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (OSError, UnicodeError) as gai:
        found, error = [], OSError(str(gai))
    for family, *_, sockaddr in found:
        unspecified = ipaddress.ip_address(sockaddr[0].split("%")[0]).is_unspecified
        try:
            return socket.create_server(
                sockaddr[:2],
                family=family,
                dualstack_ipv6=family == socket.AF_INET6
                and unspecified
                and socket.has_dualstack_ipv6(),
            )
        except OSError as tried:
            error = tried
    raise ValueError(
        f"{address}: process 0 cannot serve on {host} port {port} "
        f"({getattr(error, 'strerror', None) or error}); pick a free port for every process, "
        f"and an address of process 0's host"
    )


def _read_line(connection: socket.socket, deadline: float, most: int = 2048) -> str:
    """The first line `connection` sends before `deadline` ('' if none: closed, silent)."""
    data = b""
    while b"\n" not in data and len(data) < most:
        connection.settimeout(max(deadline - time.monotonic(), 0.01))
        try:
            chunk = connection.recv(most)
        except OSError:
            break
        if not chunk:
            break
        data += chunk
    return data.split(b"\n", 1)[0].decode(errors="replace").strip() if b"\n" in data else ""


def _warn(line: str) -> None:
    print(f"warning: {line}", file=sys.stderr, flush=True)


def _ranges(present: list[int], num_processes: int, most: int = 8) -> str:
    """The ids 1..num_processes-1 not in `present` (sorted), as ranges: '2, 4-999'."""
    spans, start = [], 1
    for i in [*present, num_processes]:
        if i > start:
            spans.append(f"{start}" if i - 1 == start else f"{start}-{i - 1}")
        start = i + 1
    return ", ".join(spans[:most]) + (", ..." if len(spans) > most else "")


class _Meeting:
    """Process 0's side of the meeting: the connections that said hello, by process id."""

    def __init__(self, address: str, num_processes: int, key: bytes):
        self.address, self.num_processes, self.key = address, num_processes, key
        self.joined: dict[int, tuple[socket.socket, str]] = {}  # id -> (connection, nonce)
        self.pending: dict[socket.socket, list] = {}  # -> [where, nonce, bytes, deadline]
        self.turned_away: list[str] = []  # why processes with the run's key were refused
        self.dropped = 0
        self.selector = selectors.DefaultSelector()

    def hold(self, server: socket.socket, deadline: float, timeout_s) -> dict:
        """Gathers every process, answers them all, returns their connections."""
        try:
            with server:
                refusal = self._gather(server, deadline, timeout_s)
            for connection, nonce in self.joined.values():  # they stop too, or go on
                with contextlib.suppress(OSError):
                    answer = ("refused", f"process 0 stopped: {refusal}") if refusal else ("ok",)
                    connection.sendall(f"{self._signed(nonce, *answer)}\n".encode())
            if refusal:
                raise ValueError(f"{self.address}: {refusal}")
        except BaseException:
            for connection, _ in self.joined.values():
                connection.close()
            raise
        return {i: connection for i, (connection, _) in self.joined.items()}

    def _gather(self, server: socket.socket, deadline: float, timeout_s) -> str | None:
        """Until processes 1..num_processes-1 all joined (None), or why the run cannot
        start at the deadline; a connection being checked never holds up another."""
        server.setblocking(False)
        self.selector.register(server, selectors.EVENT_READ)
        try:
            while len(self.joined) < self.num_processes - 1:
                now = time.monotonic()
                if now >= deadline:
                    return self._missing(timeout_s)
                for connection, (where, *_, expires) in list(self.pending.items()):
                    if now >= expires:
                        self._drop(connection, where, f"it said no hello within {HELLO_S} s")
                for ready, _ in self.selector.select(timeout=min(deadline - now, 0.5)):
                    if ready.fileobj is server:
                        self._accept(server)
                    else:
                        self._read(ready.fileobj)
            return None
        finally:
            for connection, (where, *_) in list(self.pending.items()):
                self._drop(connection, where, "the meeting ended before its hello")
            self.selector.close()

    def _accept(self, server: socket.socket) -> None:
        try:
            connection, peer = server.accept()
        except OSError:
            return
        where = f"[{peer[0]}]:{peer[1]}" if ":" in peer[0] else f"{peer[0]}:{peer[1]}"
        nonce = secrets.token_hex(16)
        connection.settimeout(2.0)  # what it is sent is short: a send never holds for long
        self.pending[connection] = [where, nonce, b"", time.monotonic() + HELLO_S]
        self.selector.register(connection, selectors.EVENT_READ)
        try:
            connection.sendall(f"{GREETING} {nonce}\n".encode())
        except OSError:
            self._drop(connection, where, "it closed at once")

    def _read(self, connection: socket.socket) -> None:
        where, nonce, data, _ = self.pending[connection]
        try:
            chunk = connection.recv(512)
        except OSError:
            chunk = b""
        data = self.pending[connection][2] = data + chunk
        if b"\n" in data:
            self._hello(connection, where, nonce, data.split(b"\n", 1)[0])
        elif not chunk:
            self._drop(connection, where, "it closed before its hello")
        elif len(data) > 512:
            self._drop(connection, where, "it sent no hello of this meeting (garbage)")

    def _hello(self, connection, where: str, nonce: str, line: bytes) -> None:
        words = line.decode(errors="replace").split()
        if not (
            len(words) == 5
            and words[0] == HELLO
            and all(w.isascii() and w.isdigit() for w in words[1:3])
            and _NONCE.fullmatch(words[3])
            and _MAC.fullmatch(words[4])
        ):
            return self._drop(connection, where, "it sent no hello of this meeting (garbage)")
        theirs, their_id, their_nonce = int(words[1]), int(words[2]), words[3]
        expected = secret.mac(self.key, "peer", nonce, theirs, their_id, their_nonce)
        if not hmac.compare_digest(words[4], expected):
            return self._drop(
                connection, where, "its hello is not signed with this run's key", "refused key"
            )
        refusal = (
            f"process {their_id} has num_processes={theirs}, process 0 has "
            f"num_processes={self.num_processes}; start every process with the same"
            if theirs != self.num_processes
            else f"two processes have process_id={their_id}; give each its own"
            if their_id in self.joined or not 0 < their_id < self.num_processes
            else None
        )
        if refusal:
            self.turned_away.append(refusal)
            answer = self._signed(their_nonce, "refused", refusal)
            return self._drop(connection, where, refusal, answer)
        self.selector.unregister(connection)
        del self.pending[connection]
        self.joined[their_id] = (connection, their_nonce)
        return None

    def _signed(self, their_nonce: str, word: str, text: str = "") -> str:
        """An answer only process 0 of this run can give to this hello."""
        return " ".join([word, secret.mac(self.key, "coordinator", their_nonce, word, text), text])

    def _drop(self, connection, where: str, why: str, answer: str = "") -> None:
        """Closes `connection` (after `answer`, if any) with one warning line."""
        if connection in self.pending:
            self.selector.unregister(connection)
            del self.pending[connection]
        with contextlib.suppress(OSError):
            if answer:
                connection.sendall(f"{answer.strip()}\n".encode())
        connection.close()
        self.dropped += 1
        if self.dropped <= MOST_WARNINGS:
            _warn(f"{self.address}: dropped a connection from {where}: {why}; the meeting goes on")
        if self.dropped == MOST_WARNINGS:
            _warn(f"{self.address}: further dropped connections are not shown")

    def _missing(self, timeout_s) -> str:
        others, joined = self.num_processes - 1, len(self.joined)
        text = (
            f"{joined} of the {others} other processes joined process 0 within {timeout_s} s "
            f"({others - joined} missing: process_id "
            f"{_ranges(sorted(self.joined), self.num_processes)}); start each with the same "
            f"command and its --process_id"
        )
        return text + (f"; turned away: {self.turned_away[-1]}" if self.turned_away else "")


class _Peer:
    """The side of the meeting of a process other than 0."""

    def __init__(self, address, num_processes, process_id, key, deadline, timeout_s):
        self.address, self.num_processes, self.process_id = address, num_processes, process_id
        self.key, self.deadline, self.timeout_s = key, deadline, timeout_s

    def meet(self, host: str, port: int) -> socket.socket:
        connection = self._connect(host, port)
        try:
            self._hello(connection)
        except BaseException:
            connection.close()
            raise
        return connection

    def _connect(self, host: str, port: int) -> socket.socket:
        while True:
            try:
                return socket.create_connection((host, port), timeout=1.0)
            except OSError:
                if time.monotonic() > self.deadline:
                    raise ValueError(
                        f"{self.address}: no coordinator answered process {self.process_id} "
                        f"of {self.num_processes} within {self.timeout_s} s; start process 0 "
                        f"there, or check the address and port"
                    ) from None
                time.sleep(0.2)

    def _hello(self, connection: socket.socket) -> None:
        greeting = _read_line(connection, self.deadline)
        words = greeting.split()
        if len(words) != 3 or " ".join(words[:2]) != GREETING or not _NONCE.fullmatch(words[2]):
            said = f"it said {greeting[:40]!r}" if greeting else "it said nothing"
            raise ValueError(
                f"{self.address}: what listens there is not process 0 of this run ({said} "
                f"within {self.timeout_s} s, not umpjax's greeting); check the address and port"
            )
        nonce = secrets.token_hex(16)
        mac = secret.mac(self.key, "peer", words[2], self.num_processes, self.process_id, nonce)
        connection.sendall(
            f"{HELLO} {self.num_processes} {self.process_id} {nonce} {mac}\n".encode()
        )
        self._check(_read_line(connection, self.deadline), nonce)

    def _check(self, answer: str, nonce: str) -> None:
        """Returns on process 0's signed ok; ValueError in one line otherwise."""
        if not answer:
            raise ValueError(
                f"{self.address}: process {self.process_id} connected, but no ok came within "
                f"{self.timeout_s} s: another process is missing, or what listens there is "
                f"not process 0 of this run"
            )
        if answer == "refused key":
            raise ValueError(
                f"{self.address}: process 0 refused process {self.process_id}'s key: give "
                f"every process the same {secret.TOKEN_ENV} (or --run_token_file)"
            )
        word, _, rest = answer.partition(" ")
        mac, _, text = rest.partition(" ")
        expected = secret.mac(self.key, "coordinator", nonce, word, text)
        if word not in ("ok", "refused") or not hmac.compare_digest(mac, expected):
            raise ValueError(
                f"{self.address}: what listens there is not process 0 of this run (its answer "
                f"{answer[:40]!r} is not signed with this run's key); check the address and port"
            )
        if word == "refused":
            raise ValueError(f"{self.address}: {text}")

"""Only the run's own processes meet (umpjax.runtime.meeting, docs/design.md §19): process 0
listens on the coordinator's host alone, a connection without the run's key (garbage,
another key, main's old hello) is dropped with one warning line and the meeting goes on,
so is a process of the run with another num_processes or a taken id; a listener without
the key cannot pose as process 0; an address or a count that is wrong is one short line;
a process stopped at once by its lifelines leaves no stale lock (tests/test_devices.py
runs two real processes beside a stranger). Threads and sockets, no jax program."""

import os
import re
import socket
import stat
import subprocess
import sys
import threading
import time

import pytest

from umpjax.runtime import lifelines, meeting, secret

KEY = b"k" * 32
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Meeting(threading.Thread):
    """`meeting.rendezvous` of one process on a thread: `.result` its connections or its
    ValueError."""

    def __init__(self, port, num_processes, process_id, key=KEY, timeout_s=10):
        super().__init__(daemon=True)
        self.args = ("localhost", port, num_processes, process_id, timeout_s, key)
        self.result = None
        self.start()
        if process_id == 0:  # listening before the others call
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not _listening(port):
                time.sleep(0.02)

    def run(self):
        try:
            self.result = meeting.rendezvous(*self.args)
        except ValueError as error:
            self.result = error

    def done(self, timeout=20):
        self.join(timeout)
        assert not self.is_alive()
        return self.result


def _listening(port) -> bool:
    with socket.socket() as probe:
        return probe.connect_ex(("127.0.0.1", port)) == 0


def _close(*results):
    for result in results:
        for connection in result.values():
            connection.close()


def _stranger(port, line: bytes) -> bytes:
    """What a stranger is answered when it sends `line` after process 0's greeting."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as connection:
        greeting = connection.recv(256)
        assert greeting.startswith(b"umpjax-meeting 2 ")
        connection.sendall(line)
        answer = b""
        try:
            while chunk := connection.recv(256):
                answer += chunk
        except ConnectionResetError:  # closed with what it sent unread
            pass
        return answer


def _hello(greeting_nonce: str, key: bytes, num_processes: int, process_id: int) -> bytes:
    nonce = "0" * 32
    mac = secret.mac(key, "peer", greeting_nonce, num_processes, process_id, nonce)
    return f"hello {num_processes} {process_id} {nonce} {mac}\n".encode()


def test_strangers_are_dropped_in_one_line_each_and_the_meeting_goes_on(capfd):
    port = _port()
    zero = Meeting(port, 2, 0)
    answers = [
        _stranger(port, b"GET / HTTP/1.1\r\nHost: x\r\n\r\n"),
        _stranger(port, b"umpjax-distributed 2 1\n"),  # main's hello: it was answered ok
        _stranger(port, bytes(range(256)) * 4),  # binary, no line
        _stranger(port, _hello("0" * 32, b"another key", 2, 1)),
        _stranger(port, _hello("0" * 32, b"another key", 3, 1)),  # another count
    ]
    with socket.create_connection(("127.0.0.1", port)) as silent:
        silent.recv(256)  # it says nothing and leaves
    one = Meeting(port, 2, 1)
    met = [zero.done(), one.done()]
    assert [sorted(m) for m in met] == [[1], [0]], met
    _close(*met)
    assert all(b"ok" not in answer for answer in answers), answers
    warnings = capfd.readouterr().err.splitlines()
    assert len(warnings) == 7, warnings  # and Meeting's own probe of the port
    for line in warnings:
        assert re.fullmatch(
            rf"warning: coordinator_address=localhost:{port}: dropped a connection from "
            rf"127\.0\.0\.1:\d+: .*; the meeting goes on",
            line,
        ), line


def test_a_stranger_that_replays_a_hello_is_dropped():
    """A hello is signed over process 0's nonce of that connection: one seen on the wire
    opens no other."""
    port = _port()
    zero = Meeting(port, 2, 0)
    replayed = _hello("f" * 32, KEY, 2, 1)  # signed for a greeting this meeting never sent
    assert _stranger(port, replayed) == b"refused key\n"
    one = Meeting(port, 2, 1)
    _close(zero.done(), one.done())


def test_a_process_with_another_key_is_told_and_the_meeting_goes_on():
    port = _port()
    zero = Meeting(port, 2, 0)
    error = Meeting(port, 2, 1, key=b"x" * 32).done()
    assert isinstance(error, ValueError) and "process 0 refused process 1's key" in str(error)
    assert "UMPJAX_RUN_TOKEN" in str(error) and "\n" not in str(error)
    met = [Meeting(port, 2, 1).done(), zero.done()]
    assert [sorted(m) for m in met] == [[0], [1]]
    _close(*met)


def test_a_second_process_1_is_turned_away_and_the_others_meet():
    port = _port()
    zero = Meeting(port, 3, 0)
    ones = [Meeting(port, 3, 1), Meeting(port, 3, 1)]
    deadline = time.monotonic() + 10
    while all(one.is_alive() for one in ones) and time.monotonic() < deadline:
        time.sleep(0.02)  # the one turned away is answered at once
    two = Meeting(port, 3, 2)
    results = [m.done() for m in (zero, *ones, two)]
    refused = [r for r in results if isinstance(r, ValueError)]
    assert len(refused) == 1 and "two processes have process_id=1" in str(refused[0])
    assert sorted(map(sorted, (r for r in results if isinstance(r, dict)))) == [[0], [0], [1, 2]]
    _close(*(r for r in results if isinstance(r, dict)))


def test_another_num_processes_is_turned_away_and_the_run_still_meets():
    port = _port()
    zero = Meeting(port, 2, 0)
    error = Meeting(port, 3, 1).done()
    assert "process 1 has num_processes=3, process 0 has num_processes=2" in str(error)
    one = Meeting(port, 2, 1)
    met = [zero.done(), one.done()]
    assert [sorted(m) for m in met] == [[1], [0]]
    _close(*met)


def test_a_listener_without_the_key_cannot_pose_as_process_0():
    with socket.socket() as fake:
        fake.bind(("127.0.0.1", 0))
        fake.listen()

        def pose():
            connection, _ = fake.accept()
            with connection:
                connection.sendall(b"umpjax-meeting 2 " + b"0" * 32 + b"\n")
                connection.recv(512)
                connection.sendall(b"ok " + b"0" * 64 + b" \n")

        threading.Thread(target=pose, daemon=True).start()
        error = Meeting(fake.getsockname()[1], 2, 1).done()
    assert "is not signed with this run's key" in str(error), error


def test_missing_processes_are_counted_not_listed():
    error = str(Meeting(_port(), 1000, 0, timeout_s=1).done())
    assert "within 1 s (999 missing: process_id 1-999); start each" in error and len(error) < 300
    port = _port()
    zero = Meeting(port, 10, 0, timeout_s=3)
    others = [Meeting(port, 10, i, timeout_s=3) for i in (3, 7)]
    assert (
        "2 of the 9 other processes joined process 0 within 3 s (7 missing: process_id "
        "1-2, 4-6, 8-9)" in str(zero.done())
    )
    for other in others:
        assert "process 0 stopped: 2 of the 9" in str(other.done())


@pytest.mark.parametrize(
    "address, said",
    [
        ("localhost:99999", "port 99999 is not in 1..65535"),
        ("localhost:0", "port 0 is not in 1..65535"),
        ("localhost:http", "must be HOST:PORT"),
        (":1234", "must be HOST:PORT"),
    ],
)
def test_a_bad_coordinator_address_is_one_line_from_the_address_check(address, said):
    with pytest.raises(ValueError) as error:
        meeting.initialize(address, 2, 0, 5)
    assert str(error.value) == f"coordinator_address={address!r}: {said}"


@pytest.fixture
def started(monkeypatch):
    """What `meeting.initialize` passes to the meeting and to jax.distributed, neither run."""
    seen = {}
    monkeypatch.setattr(meeting, "rendezvous", lambda *args: seen.update(rendezvous=args) or {})
    monkeypatch.setattr(
        lifelines, "watch", lambda *a, **k: type("W", (), {"started": lambda self: None})()
    )
    monkeypatch.setattr(meeting.jax.distributed, "initialize", lambda *a, **k: seen.update(jax=k))
    monkeypatch.delenv(secret.TOKEN_ENV, raising=False)
    return seen


def test_every_listener_binds_to_the_coordinator_host_unless_told(started, monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    meeting.initialize("127.0.0.1:1234", 2, 0, 5)
    assert started["rendezvous"][-1] == "127.0.0.1"  # the meeting's
    assert started["jax"]["coordinator_bind_address"] == "127.0.0.1:1234"  # jax's: not [::]
    with meeting._serve("a", "localhost", _port()) as server:
        assert server.getsockname()[0] in ("127.0.0.1", "::1")
    # Every interface when asked, with a shared secret; none without one.
    with pytest.raises(
        ValueError, match=r"\(host '127.0.0.1', bind address '::'\) needs a shared secret: set UMP"
    ):
        meeting.initialize("127.0.0.1:1234", 2, 0, 5, bind_address="::")
    meeting.initialize("127.0.0.1:1234", 2, 0, 5, bind_address="[::]:1234", token="s")
    assert started["jax"]["coordinator_bind_address"] == "[::]:1234"
    with pytest.raises(ValueError, match=r"^coordinator_bind_address='0.0.0.0:1': port 1 is"):
        meeting.initialize("127.0.0.1:1234", 2, 0, 5, bind_address="0.0.0.0:1")
    with pytest.raises(ValueError, match=r"^coordinator_address=10.1.2.3:1234: a run beyond "):
        meeting.initialize("10.1.2.3:1234", 2, 1, 5)
    with pytest.raises(ValueError, match=r"^run_token_file='/no/such': cannot read it \(No such"):
        secret.read_token_file("/no/such")


def test_the_key_of_a_run_within_one_host_is_the_users_alone(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(secret.TOKEN_ENV, raising=False)
    key = secret.run_key(None, "a", "localhost", "127.0.0.1")
    path = tmp_path / "umpjax" / "run_key"
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert secret.run_key(None, "a", "localhost", "::1") == key  # made once
    assert secret.run_key("t", "a", "localhost", "localhost") != key
    monkeypatch.setenv(secret.TOKEN_ENV, "t")
    assert secret.run_key(None, "a", "10.1.2.3", "10.1.2.3") == secret.run_key("t", "", "", "")
    monkeypatch.setenv(secret.TOKEN_ENV, " ")
    with pytest.raises(ValueError, match=r"^UMPJAX_RUN_TOKEN \(or --run_token_file\) is empty"):
        secret.run_key(None, "a", "localhost", "localhost")
    os.chmod(path, 0o644)
    with pytest.raises(ValueError, match=r"readable by them alone \(it has mode 644\); chmod"):
        secret.user_key()
    (tmp_path / "token").write_text("  \n")
    with pytest.raises(ValueError, match=r"^run_token_file='.*token': is empty"):
        secret.read_token_file(str(tmp_path / "token"))


STOPPED_IN_A_LOCK = """
import socket, sys, time
from umpjax.runtime import lifelines
from umpjax.storage import workdirs
ours, theirs = socket.socketpair()
watched = lifelines.Lifelines("coordinator_address=h:1", 2, 0, {1: ours})
watched.start()
watched.started()
with workdirs.lock(sys.argv[1]):
    theirs.close()  # process 1 dies
    time.sleep(60)
"""


@pytest.mark.parametrize("written", [False, True])
def test_a_process_stopped_by_a_dead_peer_leaves_no_stale_lock(tmp_path, written):
    workdir = tmp_path / "new" / "run"
    script = STOPPED_IN_A_LOCK
    if written:  # a run that wrote something keeps it, to resume
        script = script.replace(
            "    theirs.close()", "    open(sys.argv[1] + '/a', 'w')\n    theirs.close()"
        )
    result = subprocess.run(
        [sys.executable, "-c", script, str(workdir)],
        env=dict(os.environ, PYTHONPATH=ROOT),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 1 and result.stderr.startswith(
        "error: coordinator_address=h:1: process 1 of 2 stopped"
    ), result.stderr
    if written:
        assert sorted(os.listdir(workdir)) == ["a"]
    else:
        assert os.listdir(tmp_path) == [], "the start left its new workdir"

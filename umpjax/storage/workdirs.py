"""A workdir has one writer at a time: `lock(workdir)` holds `<workdir>/.lock`, a file that
names the owner's pid, for the duration of a training or evaluation run.

A second run on a locked workdir is refused in one line naming the owner; a lock whose
owner is no longer running (a killed run) is stale, and is taken over with a warning.
Every file a run writes goes through `atomic_write` (JSON through `write_json_atomic`), so
a reader never sees half a file and a failed write (a full disk) leaves no temporary.

SIGINT and SIGTERM (`handle_interrupts`, which the command lines install) raise
`Interrupted` between two writes, never inside an `uninterrupted` block (an
`atomic_write`, a checkpoint's save): what was written stays whole, and the same command
resumes.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys

LOCK = ".lock"


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived; str(): the one line a command prints, naming where it
    stopped (`where`, e.g. 'il epoch 3'). Not an Exception, as KeyboardInterrupt is not:
    code that skips a file it cannot read (`except Exception`) does not take it for one."""

    def __init__(self, signum: int, where: str = ""):
        self.signum = signum
        super().__init__(f"interrupted{f' at {where}' if where else ''}; the same command resumes")


_deferring = 0  # depth of nested `uninterrupted` blocks
_pending: list[int] = []  # a signal that arrived inside one


def _on_signal(signum, frame) -> None:
    del frame
    if _deferring:
        _pending.append(signum)
    else:
        raise Interrupted(signum)


def handle_interrupts() -> None:
    """SIGINT and SIGTERM raise `Interrupted` (call it in the main thread)."""
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _on_signal)


@contextlib.contextmanager
def uninterrupted():
    """The block runs to its end whatever signal arrives; one that arrived is raised as
    `Interrupted` when the outermost block ends (unless the block raised)."""
    global _deferring
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
    if not _deferring and _pending:
        signum = _pending[0]
        _pending.clear()
        raise Interrupted(signum)


def check_writable(workdir: str) -> None:
    """ValueError in one line unless `workdir` is (or can be made) a writable directory."""
    if os.path.exists(workdir) and not os.path.isdir(workdir):
        raise ValueError(f"workdir={workdir!r}: is a file, not a directory")
    existing = os.path.abspath(workdir)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise ValueError(f"workdir={workdir!r}: {existing} is a file, not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"workdir={workdir!r}: {existing} is not writable")


def _owner(path: str) -> int | None:
    try:
        with open(path) as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


@contextlib.contextmanager
def lock(workdir: str, hold: bool = True):
    """Creates `workdir` if needed and holds its lock while the block runs (`hold` False:
    only creates it; the other processes of a multi-process run leave the lock to
    process 0's)."""
    check_writable(workdir)
    os.makedirs(workdir, exist_ok=True)
    if not hold:
        yield
        return
    path = os.path.join(workdir, LOCK)
    mine = f"{path}.{os.getpid()}"
    try:
        with open(mine, "w") as f:
            f.write(f"{os.getpid()}\n")
        while True:
            try:
                os.link(mine, path)  # atomic, and the lock holds the pid from the start
                break
            except FileExistsError:
                owner = _owner(path)
                if owner is not None and _running(owner):
                    raise ValueError(
                        f"workdir={workdir!r}: in use by process {owner} (its "
                        f"lock is {path}); wait for it to finish"
                    ) from None
                print(
                    f"warning: {path}: taking over the stale lock of process {owner}, "
                    f"which is no longer running",
                    file=sys.stderr,
                    flush=True,
                )
                with contextlib.suppress(FileNotFoundError):
                    os.remove(path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(mine)
    try:
        yield
    finally:
        os.remove(path)


@contextlib.contextmanager
def atomic_write(path: str, mode: str = "w", **kwargs):
    """`open(path, mode)` for writing, atomically: the block writes a temporary beside
    `path` that replaces it when the block ends, uninterrupted; if the block (or the disk)
    fails, `path` is left as it was and the temporary is removed."""
    tmp = f"{path}.tmp{os.getpid()}"
    with uninterrupted():
        try:
            with open(tmp, mode, **kwargs) as f:
                yield f
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.remove(tmp)
            raise


def write_json_atomic(path: str, data) -> None:
    with atomic_write(path) as f:
        json.dump(data, f, indent=1)

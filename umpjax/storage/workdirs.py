"""A workdir has one writer at a time: `lock(workdir)` holds `<workdir>/.lock`, a file that
names the owner's pid, for the duration of a training or evaluation run.

A second run on a locked workdir is refused in one line naming the owner; a lock whose
owner is no longer running (a killed run) is stale, and is taken over with a warning
(`lock_owner` says who holds a workdir now).

Every file or folder a run writes goes through `staged`, the one atomic write: it is
written into a temporary folder beside its target and moved into place when it is whole
(`atomic_write` for one file opened for writing, `write_json_atomic` for JSON; the
evaluation's files of one commit, a figure, a GIF, an exported policy's folder). A reader
never sees half a file, a failed write (a full disk) leaves the target as it was and no
temporary, and what a killed run left (`clean_temporaries`) is removed by the next run.

SIGINT and SIGTERM (`handle_interrupts`, which the command lines install) raise
`Interrupted` between two writes, never inside an `uninterrupted` block (an
`atomic_write`, a checkpoint's save): what was written stays whole, and the same command
resumes. A command then ends at once (`stop`); and within a few seconds of the first
signal whatever its main thread does (`stop_within`): Python runs a signal's handler only
between two bytecodes of the main thread, which a compiled call (an XLA compilation, a
training chunk of minutes) can hold off until it ends, or which can land in a callback
that swallows the exception.
"""

from __future__ import annotations

import _thread
import contextlib
import glob
import json
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence

from umpjax.runtime import lifelines

LOCK = ".lock"


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived; str(): the one line a command prints, naming where it
    stops (`where`, by default what `resumes_at` named last, e.g. 'il epoch 3'). Not an
    Exception, as KeyboardInterrupt is not: code that skips a file it cannot read
    (`except Exception`) does not take it for one."""

    def __init__(self, signum: int, where: str | None = None):
        self.signum = signum
        where = _resumes_at if where is None else where
        super().__init__(f"interrupted{f' at {where}' if where else ''}; the same command resumes")


_deferring = 0  # depth of nested `uninterrupted` blocks
_pending: list[int] = []  # a signal that arrived inside one
_writing = threading.RLock()  # held by the outermost `uninterrupted` block: `stop` waits
_stopping = threading.Lock()  # taken by the first `stop`, for good
_resumes_at = ""  # `resumes_at`'s
_held: set[str] = set()  # the lock files this process holds (`lock`)
SIGNALS = (signal.SIGINT, signal.SIGTERM)


def resumes_at(where: str) -> None:
    """Names where the same command resumes if interrupted now (e.g. 'il epoch 3', the
    newest checkpoint), for `Interrupted`'s line; '' names nothing."""
    global _resumes_at
    _resumes_at = where


def _on_signal(signum, frame) -> None:
    del frame
    if _deferring:
        _pending.append(signum)
    else:
        raise Interrupted(signum)


def _unraisable(hook):
    """sys.unraisablehook: an `Interrupted` raised where Python drops exceptions (a signal
    handled inside a garbage collector's callback, which jaxlib runs while it compiles)
    is raised again at the main thread's next bytecode, instead of a traceback."""

    def unraisable(unraisable) -> None:
        if isinstance(unraisable.exc_value, Interrupted):
            _thread.interrupt_main(unraisable.exc_value.signum)
        else:
            hook(unraisable)

    unraisable.interrupts = True
    return unraisable


def handle_interrupts() -> None:
    """SIGINT and SIGTERM raise `Interrupted` (call it in the main thread)."""
    for signum in SIGNALS:
        signal.signal(signum, _on_signal)
    if not getattr(sys.unraisablehook, "interrupts", False):
        sys.unraisablehook = _unraisable(sys.unraisablehook)


@contextlib.contextmanager
def uninterrupted():
    """The block runs to its end whatever signal arrives (and `stop` waits for it); one
    that arrived is raised as `Interrupted` when the outermost block ends (unless the
    block raised)."""
    global _deferring
    with _writing:
        _deferring += 1
        try:
            yield
        finally:
            _deferring -= 1
    if not _deferring and _pending:
        signum = _pending[0]
        _pending.clear()
        raise Interrupted(signum)


def stop(line: str, status: int, tell_others=None) -> None:
    """Ends the process now, after an interrupt: `line` on stderr, the workdir locks it
    holds removed, `tell_others(line, status)` (the other processes of a multi-process
    run), exit status `status` (`os._exit`: no wait for a compiled call under way, whose
    results would be dropped anyway). Never inside an `uninterrupted` block: it waits for
    the block to end, and what was written is whole. Whoever calls it second (the main
    thread and `stop_within`'s watchdog) waits here until the process has ended."""
    with _writing:
        _stopping.acquire()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        with contextlib.suppress(OSError):  # sys.stderr may drop other threads' writes
            os.write(2, (line + "\n").encode(errors="replace"))
        for path in list(_held):
            with contextlib.suppress(OSError):
                if _owner(path) == os.getpid():
                    os.remove(path)
        if tell_others is not None:
            tell_others(line, status)
        os._exit(status)


def stop_within(seconds: float, tell_others=None) -> None:
    """After the first SIGINT or SIGTERM, `stop` ends the process within `seconds` (plus
    a save under way) if the main thread has not by then, naming where the same command
    resumes (`resumes_at`). A watchdog thread hears the signal from the C-level handler
    (`signal.set_wakeup_fd`), not from Python's, which a compiled call holds off. Call it
    in the main thread, once; in a command only (it ends the process)."""
    read, write = os.pipe()
    os.set_blocking(write, False)
    signal.set_wakeup_fd(write, warn_on_full_buffer=False)

    def watch() -> None:
        heard = b""
        while not set(heard) & set(SIGNALS):
            heard = os.read(read, 64)
        time.sleep(seconds)
        signum = next(s for s in heard if s in SIGNALS)
        stop(str(Interrupted(signum)), 128 + signum, tell_others)

    threading.Thread(target=watch, name="umpjax-interrupts", daemon=True).start()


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


def lock_owner(workdir: str) -> int | None:
    """The pid of the running process that holds `workdir`'s lock (a training or an
    evaluation writing there now), or None: no lock, or a stale one of a killed run."""
    owner = _owner(os.path.join(workdir, LOCK))
    return owner if owner is not None and _running(owner) else None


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
    process 0's). When the block ends, or this process is stopped at once in it (a
    multi-process run whose peer died: `lifelines.cleanup_on_abort`), the lock is removed,
    and so are the folders this call created if nothing was written in them: a failed
    start leaves no stale lock and no empty workdir."""
    check_writable(workdir)
    created, folder = [], os.path.abspath(workdir)
    while not os.path.exists(folder):  # the folders makedirs creates, deepest first
        created.append(folder)
        folder = os.path.dirname(folder)
    path = os.path.join(workdir, LOCK) if hold else None

    def release(held: bool = True) -> None:
        if held and path:
            _held.discard(path)
            with contextlib.suppress(FileNotFoundError):
                os.remove(path)
        for folder in created:
            with contextlib.suppress(OSError):  # not empty: the run wrote there
                os.rmdir(folder)

    try:
        os.makedirs(workdir, exist_ok=True)
        if path:
            _take(workdir, path)
            _held.add(path)  # removed by `stop` too, when a signal ends the process at once
    except BaseException:
        release(held=False)
        raise
    try:
        with lifelines.cleanup_on_abort(release):
            yield
    finally:
        release()


def _take(workdir: str, path: str) -> None:
    """Takes the lock `path` of `workdir` (a stale one with a warning)."""
    mine = f"{path}.{os.getpid()}"
    try:
        with open(mine, "w") as f:
            f.write(f"{os.getpid()}\n")
        while True:
            try:
                os.link(mine, path)  # atomic, and the lock holds the pid from the start
                return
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


STAGING = ".staging-"  # the prefix of `staged`'s temporary folders


@contextlib.contextmanager
def staged(folder: str, last: Sequence[str] = ()) -> Iterator[str]:
    """The one atomic write: yields a new temporary folder inside `folder` (created if
    missing), for the block to write files or folders into; when the block ends, each
    replaces the entry of the same name in `folder` (`os.replace`, atomic on one
    filesystem), uninterrupted, the names in `last` last in that order (results.json after
    its coverage.npz). If the block (or the disk) fails, or an interrupt arrives while it
    writes, `folder` is left as it was. The temporary folder is always removed; one that a
    killed run left behind, `clean_temporaries` removes."""
    os.makedirs(folder, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=STAGING, dir=folder)
    try:
        yield staging
        with uninterrupted():
            names = sorted(
                os.listdir(staging),
                key=lambda name: (name in last, name in last and last.index(name)),
            )
            for name in names:
                os.replace(os.path.join(staging, name), os.path.join(folder, name))
    finally:
        shutil.rmtree(staging, ignore_errors=True)


@contextlib.contextmanager
def atomic_write(path: str, mode: str = "w", **kwargs):
    """`open(path, mode)` for writing, atomically (`staged`): the file replaces `path` when
    the block ends; if the block (or the disk) fails, `path` is left as it was."""
    with staged(os.path.dirname(os.path.abspath(path))) as staging:
        with open(os.path.join(staging, os.path.basename(path)), mode, **kwargs) as f:
            yield f


def write_json_atomic(path: str, data) -> None:
    with atomic_write(path) as f:
        json.dump(data, f, indent=1)


# What killed runs of earlier versions left: atomic_write's `<name>.tmp<pid>`.
_OLD_TEMPORARIES = ("*.tmp[0-9]*",)


def clean_temporaries(workdir: str, patterns: Sequence[str] = ()) -> list[str]:
    """Removes what killed runs left under `workdir` (call it holding the workdir's lock):
    the folders of unfinished `staged` writes, the temporaries of earlier versions, and
    what matches the extra glob `patterns` in `workdir` itself; returns the paths removed.
    Not looked into: `checkpoints/` (orbax's own temporaries are orbax's) and a folder
    locked by another run (an evaluation workdir inside a training's)."""
    found = set()
    for root, folders, _ in os.walk(workdir):
        found |= {os.path.join(root, name) for name in folders if name.startswith(STAGING)}
        folders[:] = [
            name
            for name in folders
            if not name.startswith(STAGING)
            and name != "checkpoints"
            and not os.path.exists(os.path.join(root, name, LOCK))
        ]
        for pattern in _OLD_TEMPORARIES:
            found |= set(glob.glob(os.path.join(glob.escape(root), pattern)))
    for pattern in patterns:
        found |= set(glob.glob(os.path.join(glob.escape(workdir), pattern)))
    for path in sorted(found):
        if os.path.isdir(path):
            shutil.rmtree(path, ignore_errors=True)
        else:
            with contextlib.suppress(FileNotFoundError):
                os.remove(path)
    return sorted(found)

"""A workdir has one writer at a time: `lock(workdir)` holds `<workdir>/.lock`, a file that
names the owner's pid, for the duration of a training or evaluation run.

A second run on a locked workdir is refused in one line naming the owner; a lock whose
owner is no longer running (a killed run) is stale, and is taken over with a warning.
Writing JSON files goes through `write_json_atomic`, so a reader never sees half a file.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys

LOCK = ".lock"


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
    with open(mine, "w") as f:
        f.write(f"{os.getpid()}\n")
    try:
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
        os.remove(mine)
    try:
        yield
    finally:
        os.remove(path)


def write_json_atomic(path: str, data) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1)
    os.replace(tmp, path)

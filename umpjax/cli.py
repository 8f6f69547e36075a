"""The command lines' frame: every expected failure (a bad flag, config file or field, a
bad workdir or checkpoint) is one line `error: ...` on stderr and exit status 1, no
traceback, and an interrupt one line too (`workdirs.Interrupted`); and JAX's persistent
compilation cache, on by default (docs/design.md §17). Its flags are defined when a
command calls for them (`run` defines --compile_cache), none on import.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import sys
import tempfile

import jax
from absl import app, flags

# jax has no public hook for its cache: `CheckedCache` wraps the one it opens.
from jax._src import compilation_cache as jax_cache, lru_cache
from jax._src.compilation_cache_interface import CacheInterface
from ml_collections import config_flags

from umpjax.storage import workdirs

# The compile cache's directory comes from --compile_cache, else from this variable, else
# the user's cache directory; one of OFF disables it.
COMPILE_CACHE_ENV = "UMPJAX_COMPILE_CACHE"
OFF = ("", "off", "none", "0")
# Keep every compiled program, not only those over jax's default of 1 s: the many small
# ones (keys, reductions, one training chunk's helpers) add up on a busy CPU.
MIN_COMPILE_SECONDS = 0.0

# Raised for bad input: configs, workdirs, checkpoints, files (a config file that does not
# load surfaces as an OSError where the config is first read).
ERRORS = (ValueError, OSError)


def default_compile_cache() -> str:
    """$UMPJAX_COMPILE_CACHE if set, else `<user cache dir>/umpjax/jax` ($XDG_CACHE_HOME or
    ~/.cache)."""
    if COMPILE_CACHE_ENV in os.environ:
        return os.environ[COMPILE_CACHE_ENV]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "umpjax", "jax")


def enable_compile_cache(path: str) -> str | None:
    """Points JAX's persistent compilation cache at `path` (created if missing), so a
    program compiled by an earlier process is loaded instead of compiled again; call it
    before the first compile. Returns the directory, or None when `path` is one of OFF or
    cannot be written (a warning on stderr, and every program compiles as without the
    cache). ValueError in one line if `path` is an existing file."""
    if path.strip().lower() in OFF:
        return None
    path = os.path.abspath(os.path.expanduser(path))
    if os.path.exists(path) and not os.path.isdir(path):
        raise ValueError(
            f"compile_cache={path!r}: is a file; give a directory, or off to disable the cache"
        )
    try:
        os.makedirs(path, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()
    except OSError as error:
        print(
            f"warning: compile_cache={path!r}: cannot write there ({error.strerror}); "
            f"compiling without the persistent cache",
            file=sys.stderr,
            flush=True,
        )
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    jax_cache.get_file_cache = _checked_file_cache
    if jax_cache._cache is not None:  # opened already (by an earlier compile): reopen
        jax_cache.reset_cache()  # the next compile opens `path`, checked
    return path


class CheckedCache(CacheInterface):
    """JAX's persistent compilation cache with every entry checked before JAX loads it.

    JAX files an executable under a hash of its program, shapes, compile options and
    versions (`<key>-cache`), and loads whatever file bears the name: a valid entry of
    another program put in its place (copied, swapped, restored from elsewhere) runs as
    that program: a wrong answer, or an AssertionError deep in JAX where its outputs
    differ. Here an entry is `<key>-umpjax-cache` and starts with a line naming its key
    and the SHA-256 of the rest; one whose line does not match (another key's, truncated,
    not ours) is removed with one warning line on stderr, and the program compiles as on
    a miss and is filed again. JAX's own entries, of other programs or of umpjax before
    the check, are not read."""

    SUFFIX = "-umpjax"
    MAGIC = b"umpjax-compile-cache-entry"

    def __init__(self, base: CacheInterface):
        self._base = base
        self._path = base._path

    def _file(self, key: str) -> str:
        return os.path.join(str(self._path), f"{key}{self.SUFFIX}{lru_cache._CACHE_SUFFIX}")

    def _header(self, key: str, value: bytes) -> bytes:
        return b"%s %s %s" % (self.MAGIC, key.encode(), hashlib.sha256(value).hexdigest().encode())

    def get(self, key: str) -> bytes | None:
        stored = self._base.get(key + self.SUFFIX)
        if stored is None:
            return None
        header, _, value = stored.partition(b"\n")
        if header == self._header(key, value):
            return value
        words = header.split()
        filed = words[1].decode(errors="replace") if len(words) == 3 else None
        why = (
            f"holds the program filed under {filed} (a swapped or copied entry)"
            if words[:1] == [self.MAGIC] and filed not in (None, key)
            else "is damaged or not an entry of umpjax"
        )
        path = self._file(key)
        print(
            f"warning: compile cache entry {path}: {why}; removed, compiling the program again",
            file=sys.stderr,
            flush=True,
        )
        with contextlib.suppress(OSError):
            os.remove(path)
        return None

    def put(self, key: str, value: bytes) -> None:
        entry = self._header(key, value) + b"\n" + value
        if getattr(self._base, "eviction_enabled", True):  # jax's size bookkeeping
            self._base.put(key + self.SUFFIX, entry)
            return
        path = self._file(key)
        if not os.path.exists(path):  # whole or absent: another process may read it now
            with workdirs.atomic_write(path, "wb") as f:
                f.write(entry)


_jax_file_cache = jax_cache.get_file_cache


def _checked_file_cache(path: str):
    """jax's `get_file_cache`, its cache wrapped in a `CheckedCache`."""
    found = _jax_file_cache(path)
    return None if found is None else (CheckedCache(found[0]), found[1])


def _define_compile_cache_flag() -> None:
    """--compile_cache, which `run` reads: every command has it, defined by the command's
    first `run` (importing this module defines no flag)."""
    if "compile_cache" not in flags.FLAGS:  # a second run in one process (a test) has it
        flags.DEFINE_string(
            "compile_cache",
            default_compile_cache(),
            f"Directory of JAX's persistent compilation cache (default ${COMPILE_CACHE_ENV} "
            f"or <user cache dir>/umpjax/jax); off disables it.",
        )


def _last_line(error: BaseException) -> str:
    """ml_collections nests a whole traceback in some messages: its last line is the cause."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return lines[-1] if lines else type(error).__name__


def _unknown_field(argv, error: BaseException) -> str:
    """'config.il.foo: no such config field' for ml_collections' bare AttributeError (its
    message: the quoted field, maybe a suggestion)."""
    missing = re.search(r"[A-Za-z_][A-Za-z0-9_]*", str(error))
    missing = missing.group(0) if missing else str(error)
    suggestion = re.search(r'Did you mean "([^"]+)"', str(error))
    hint = f"; did you mean {suggestion.group(1)}?" if suggestion else ""
    where = missing
    for arg in argv[1:]:
        name = arg.split("=", 1)[0].lstrip("-")
        if name.startswith("config") and missing in name.split("."):
            where = name
            break
    return f"{where}: no such config field{hint}"


def define_config_file(name: str, default: str | None, help_string: str, **kwargs):
    """`config_flags.DEFINE_config_file` with one-line errors: with a default file,
    ml_collections applies the `--config.<field>=value` overrides of sys.argv here."""
    try:
        return config_flags.DEFINE_config_file(name, default, help_string, **kwargs)
    except (AttributeError, KeyError) as error:
        sys.exit(f"error: {_unknown_field(sys.argv, error)}")


def define_distributed_flags() -> None:
    """The flags of a multi-process run (`initialize_distributed`)."""
    flags.DEFINE_string(
        "coordinator_address",
        None,
        "HOST:PORT of process 0 in a multi-process run (default: $JAX_COORDINATOR_ADDRESS; "
        "none: one process)",
    )
    flags.DEFINE_integer(
        "num_processes", None, "processes of the run (default: $JAX_NUM_PROCESSES, or 1)"
    )
    flags.DEFINE_integer(
        "process_id", None, "this process, 0..num_processes-1 (default: $JAX_PROCESS_ID, or 0)"
    )
    flags.DEFINE_integer(
        "distributed_timeout", 300, "seconds to wait for every process to join the coordinator"
    )


def _flag_or_env(name: str, env: str, default: int) -> int:
    value = getattr(flags.FLAGS, name)
    if value is not None:
        return value
    try:
        return int(os.environ.get(env, default))
    except ValueError:
        raise ValueError(f"{env}={os.environ[env]!r}: must be an integer") from None


def initialize_distributed() -> None:
    """Joins a multi-process run (`umpjax.runtime.devices.initialize`) when the flags of
    `define_distributed_flags` or the environment name a coordinator; call it first."""
    from umpjax.runtime import devices

    devices.initialize(
        flags.FLAGS.coordinator_address or os.environ.get("JAX_COORDINATOR_ADDRESS", ""),
        _flag_or_env("num_processes", "JAX_NUM_PROCESSES", 1),
        _flag_or_env("process_id", "JAX_PROCESS_ID", 0),
        flags.FLAGS.distributed_timeout,
    )


def describe(text: str, names) -> None:
    """`--help` prints `text`, then the flags `names` (absl shows the main module's)."""
    sys.modules["__main__"].__doc__ = text.replace("%", "%%")
    for name in names:
        flags.FLAGS.register_key_flag_for_module(sys.argv[0], flags.FLAGS[name])


def parse_flags(argv):
    """absl's flag parsing, each error in one line."""
    try:
        return flags.FLAGS(argv)
    except (AttributeError, KeyError) as error:
        sys.exit(f"error: {_unknown_field(argv, error)}")
    except (flags.Error, *ERRORS) as error:
        sys.exit(f"error: {_last_line(error)}")


# The most seconds from the first SIGINT or SIGTERM to a command's exit, a save under way
# aside: the main thread stops sooner where it can (between two compiled calls).
STOP_SECONDS = 3.0


def run(main) -> None:
    """app.run(main) with one-line errors, the compile cache enabled first (the flag
    --compile_cache defined here); SIGINT and SIGTERM stop it between two writes with one
    line and exit status 128 + the signal (130 for Ctrl-C), as a shell reports a process
    the signal killed, within `STOP_SECONDS` of the first signal whatever it computes."""
    from umpjax.runtime import devices

    _define_compile_cache_flag()

    def checked(argv):
        workdirs.handle_interrupts()
        workdirs.stop_within(STOP_SECONDS, devices.stopping)  # the others stop too
        try:
            enable_compile_cache(flags.FLAGS.compile_cache)
            main(argv)
        except workdirs.Interrupted as interrupt:
            workdirs.stop(str(interrupt), 128 + interrupt.signum, devices.stopping)
        except ERRORS as error:
            line = f"error: {_last_line(error)}"
            print(line, file=sys.stderr, flush=True)
            devices.stopping(line, 1)
            sys.exit(1)

    app.run(checked, flags_parser=parse_flags)

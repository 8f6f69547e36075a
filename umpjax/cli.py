"""The command lines' frame: every expected failure (a bad flag, config file or field, a
bad workdir or checkpoint) is one line `error: ...` on stderr and exit status 1, no
traceback, and an interrupt one line too (`workdirs.Interrupted`); and JAX's persistent
compilation cache, on by default (docs/design.md §17). Its flags are defined when a
command calls for them (`run` defines --compile_cache), none on import.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import os
import re
import sys
import tempfile
import traceback
from collections.abc import Callable

import jax
import ml_collections
from absl import app, flags

# jax has no public hook for its cache: `CheckedCache` wraps the one it opens.
from jax._src import compilation_cache as jax_cache, lru_cache
from jax._src.compilation_cache_interface import CacheInterface
from ml_collections import config_flags

from umpjax import configs
from umpjax.policies import policy_names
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
        self._warned = False

    def _cannot(self, what: str, error: OSError) -> None:
        """One warning line on stderr, the first time an entry cannot be read or written
        (a full disk, a directory made read-only), instead of JAX's UserWarning per entry;
        the programs run as without the cache."""
        if not self._warned:
            self._warned = True
            print(
                f"warning: compile cache {self._path}: cannot {what} an entry "
                f"({error.strerror or error}); programs compile as without the cache",
                file=sys.stderr,
                flush=True,
            )

    def _file(self, key: str) -> str:
        return os.path.join(str(self._path), f"{key}{self.SUFFIX}{lru_cache._CACHE_SUFFIX}")

    def _header(self, key: str, value: bytes) -> bytes:
        return b"%s %s %s" % (self.MAGIC, key.encode(), hashlib.sha256(value).hexdigest().encode())

    def get(self, key: str) -> bytes | None:
        try:
            stored = self._base.get(key + self.SUFFIX)
        except OSError as error:
            self._cannot("read", error)
            return None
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
        path = self._file(key)
        try:
            if getattr(self._base, "eviction_enabled", True):  # jax's size bookkeeping
                self._base.put(key + self.SUFFIX, entry)
            elif not os.path.exists(path):  # whole or absent: another process may read it
                with workdirs.atomic_write(path, "wb") as f:
                    f.write(entry)
        except OSError as error:
            self._cannot("write", error)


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
    renamed = policy_names.RENAMED.get(missing)  # an earlier version's stage name
    hint = f"; the stage is called {renamed!r} (config.{renamed})" if renamed else hint
    where = missing
    for arg in argv[1:]:
        name = arg.split("=", 1)[0].lstrip("-")
        if name.startswith("config") and missing in name.split("."):
            where = name
            break
    return f"{where}: no such config field{hint}"


class ConfigFileError(Exception):
    """A config file that does not load: str() is the one line naming the file, the line
    and the exception (`load_config_file`). Not a ValueError, which absl would prefix with
    the flag."""


def _config_error(path: str, error: BaseException) -> ConfigFileError:
    """The one line of an exception that loading or calling the config file `path` raised:
    the line of `path` it came from (the innermost), and the exception's last line."""
    frames = [(f.filename, f.lineno) for f in traceback.extract_tb(error.__traceback__)]
    if isinstance(error, SyntaxError):
        frames.append((error.filename, error.lineno))
    line = None
    for filename, lineno in frames:
        if filename and os.path.abspath(filename) == os.path.abspath(path):
            line = lineno
    text = error.msg if isinstance(error, SyntaxError) else _last_line(error)
    where = f"{path}, line {line}" if line else path
    return ConfigFileError(f"{where}: {type(error).__name__}: {text}")


def load_config_module(path: str):
    """The module of the config file `path`, which defines get_config; ConfigFileError in
    one line if it does not exist, does not load (a syntax error, an import that fails)
    or has no get_config. A shipped config's name (`il_rl.py`, `configs/il_rl.py`) is
    found in the package (`umpjax.configs.resolve`)."""
    path = configs.resolve(path)
    if not os.path.isfile(path):
        raise ConfigFileError(
            f"config={path!r}: no such file, nor a shipped config ({', '.join(configs.names())})"
        )
    spec = importlib.util.spec_from_file_location("umpjax_config_file", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as error:  # noqa: BLE001 — whatever the file raises is its error
        raise _config_error(path, error) from None
    if not callable(getattr(module, "get_config", None)):
        raise ConfigFileError(
            f"{path}: defines no get_config(); a config file's get_config(variant=None) "
            f"returns the config, as umpjax/configs/il_rl.py's does"
        )
    return module


def load_config_file(spec: str):
    """get_config(VARIANT) of the config file of `spec`, FILE[:VARIANT] (split at the
    first colon, as ml_collections does); ConfigFileError in one line if it raises."""
    path, *variant = spec.split(":", 1)
    module = load_config_module(path)
    path = configs.resolve(path)  # a shipped one's errors name its file
    try:
        config = module.get_config(*variant)
    except Exception as error:  # noqa: BLE001 — whatever get_config raises is its error
        raise _config_error(path, error) from None
    if not isinstance(config, (dict, ml_collections.ConfigDict)):
        raise ConfigFileError(
            f"{path}: get_config() returned {type(config).__name__}, not a config (an "
            f"ml_collections.ConfigDict of the fields, as umpjax/configs/il_rl.py's)"
        )
    return config


class _ConfigFileParser(flags.ArgumentParser):
    """What ml_collections' parser of --config=FILE[:VARIANT] does, its errors one line
    (`load_config_file`) and raised at once (ml_collections defers an OSError)."""

    def __init__(self, name: str, lock_config: bool):
        self.name, self._lock_config = name, lock_config

    def parse(self, path):
        config = load_config_file(path)
        if self._lock_config and callable(getattr(config, "lock", None)):
            config.lock()
        return config


def define_config_file(name: str, default: str | None, help_string: str, **kwargs):
    """`config_flags.DEFINE_config_file` with one-line errors: with a default file,
    ml_collections applies the `--config.<field>=value` overrides of sys.argv here."""
    holder = config_flags.DEFINE_config_file(name, None, help_string, **kwargs)
    flags.FLAGS[name].parser = _ConfigFileParser(name, kwargs.get("lock_config", True))
    if default is not None:
        try:
            flags.FLAGS.set_default(name, default)
        except (AttributeError, KeyError) as error:
            sys.exit(f"error: {_unknown_field(sys.argv, error)}")
        except ConfigFileError as error:
            sys.exit(f"error: {error}")
    return holder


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
    flags.DEFINE_string(
        "coordinator_bind_address",
        None,
        "the host process 0 listens on (default: $JAX_COORDINATOR_BIND_ADDRESS, or the "
        "coordinator_address's host; 0.0.0.0 or :: for every interface)",
    )
    flags.DEFINE_string(
        "run_token_file",
        None,
        "a file holding the run's shared secret, the same for every process (default: "
        "$UMPJAX_RUN_TOKEN_FILE, or the secret $UMPJAX_RUN_TOKEN; a run within one host's "
        "loopback may omit both)",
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
    """Joins a multi-process run (`umpjax.runtime.meeting.initialize`) when the flags of
    `define_distributed_flags` or the environment name a coordinator; call it first."""
    from umpjax.runtime import meeting, secret

    token_file = flags.FLAGS.run_token_file or os.environ.get("UMPJAX_RUN_TOKEN_FILE")
    meeting.initialize(
        flags.FLAGS.coordinator_address or os.environ.get("JAX_COORDINATOR_ADDRESS", ""),
        _flag_or_env("num_processes", "JAX_NUM_PROCESSES", 1),
        _flag_or_env("process_id", "JAX_PROCESS_ID", 0),
        flags.FLAGS.distributed_timeout,
        bind_address=flags.FLAGS.coordinator_bind_address
        or os.environ.get("JAX_COORDINATOR_BIND_ADDRESS", ""),
        token=secret.read_token_file(token_file) if token_file else None,
    )


# absl's help flags (--help, -?, --helpfull, ...): each prints the usage and exits.
_HELP = re.compile(r"--?(\?|help|helpshort|helpfull|helpxml)(=.*)?")
_help_text: list[Callable[[str | None], str]] = []  # `describe`'s, for the next parse


def describe(text: str | Callable[[str | None], str], names) -> None:
    """`--help` prints `text`, then the flags `names` (absl shows the main module's).
    text: or a function of the command line's --config (None: not given), called only
    when a help flag is given (`parse_flags`)."""
    if callable(text):
        _help_text[:] = [text]
    else:
        _help_text.clear()
        sys.modules["__main__"].__doc__ = text.replace("%", "%%")
    for name in names:
        flags.FLAGS.register_key_flag_for_module(sys.argv[0], flags.FLAGS[name])


def _argument(argv, name: str) -> str | None:
    """The value of the last --name=VALUE (or --name VALUE) of `argv`, None if absent."""
    value = None
    for i, arg in enumerate(argv[1:], 1):
        if arg == "--":
            break
        flag, sep, rest = arg.lstrip("-").partition("=")
        if arg.startswith("-") and flag == name:
            value = rest if sep else (argv[i + 1] if i + 1 < len(argv) else None)
    return value


def parse_flags(argv):
    """absl's flag parsing, each error in one line, and a help flag's exit status 0."""
    try:
        if _help_text and any(_HELP.fullmatch(arg) for arg in argv[1:]):
            help_text = _help_text[0](_argument(argv, "config"))
            sys.modules["__main__"].__doc__ = help_text.replace("%", "%%")
        return flags.FLAGS(argv)
    except SystemExit as done:  # a help flag, which absl ends with status 1
        sys.exit(0 if done.code == 1 else done.code)
    except ConfigFileError as error:
        sys.exit(f"error: {error}")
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
    from umpjax.runtime import lifelines

    _define_compile_cache_flag()

    def checked(argv):
        workdirs.handle_interrupts()
        workdirs.stop_within(STOP_SECONDS, lifelines.stopping)  # the others stop too
        try:
            enable_compile_cache(flags.FLAGS.compile_cache)
            main(argv)
        except workdirs.Interrupted as interrupt:
            workdirs.stop(str(interrupt), 128 + interrupt.signum, lifelines.stopping)
        except ERRORS as error:
            line = f"error: {_last_line(error)}"
            print(line, file=sys.stderr, flush=True)
            lifelines.stopping(line, 1)
            sys.exit(1)

    app.run(checked, flags_parser=parse_flags)

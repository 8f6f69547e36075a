"""The shared secret of a multi-process run's meeting (`umpjax.runtime.meeting`): the key
of its HMACs, derived from `$UMPJAX_RUN_TOKEN` or the file of --run_token_file (the same for
every process), or, for a run within one host's loopback, from this user's own key file
(`user_key`), which only the user can read (docs/design.md §19)."""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import ipaddress
import os
import secrets
import socket

TOKEN_ENV = "UMPJAX_RUN_TOKEN"


def run_key(token: str | None, address: str, host: str, bind_host: str) -> bytes:
    """The key of the meeting's HMACs: derived from `token` (None: `$UMPJAX_RUN_TOKEN`),
    else, when `host` and `bind_host` are both this host's loopback (no process of
    another host can take part), from this user's key (`user_key`). ValueError in one
    line otherwise: a run that listens beyond loopback needs the shared token."""
    token = os.environ.get(TOKEN_ENV) if token is None else token
    if token is not None:
        if not token.strip():
            raise ValueError(
                f"{TOKEN_ENV} (or --run_token_file) is empty: give every process the same "
                f"secret, e.g. the output of python -c 'import secrets; print(secrets.token_hex())'"
            )
        return _derive(token.strip().encode())
    if _loopback(host) and _loopback(bind_host):
        return _derive(user_key())
    where = f"host {host!r}" + (f", bind address {bind_host!r}" if bind_host != host else "")
    raise ValueError(
        f"{address}: a run beyond this host's loopback ({where}) needs a shared secret: "
        f"set {TOKEN_ENV} (or --run_token_file) to the same value for every process"
    )


def read_token_file(path: str) -> str:
    """The token that the file `path` holds (--run_token_file); ValueError in one line."""
    try:
        with open(path) as f:
            token = f.read().strip()
    except (OSError, UnicodeDecodeError) as error:
        why = getattr(error, "strerror", None) or error
        raise ValueError(f"run_token_file={path!r}: cannot read it ({why})") from None
    if not token:
        raise ValueError(f"run_token_file={path!r}: is empty; write the run's secret in it")
    return token


def user_key() -> bytes:
    """This user's secret for runs within one host: `<user cache dir>/umpjax/run_key`
    ($XDG_CACHE_HOME or ~/.cache), made at first use (random, mode 600). ValueError in
    one line if it cannot be made or read, or others may read it."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = os.path.join(base, "umpjax", "run_key")
    try:
        if not os.path.exists(path):
            _make_key(path)
        with open(path, "rb") as f:
            stat, key = os.fstat(f.fileno()), f.read().strip()
    except OSError as error:
        raise ValueError(
            f"{path}: cannot make or read this user's run key ({error.strerror or error}); "
            f"set {TOKEN_ENV} for every process instead"
        ) from None
    if stat.st_uid != os.getuid() or stat.st_mode & 0o077:
        raise ValueError(
            f"{path}: must be this user's and readable by them alone (it has mode "
            f"{stat.st_mode & 0o777:o}); chmod 600 it, or set {TOKEN_ENV}"
        )
    if len(key) < 32:
        raise ValueError(f"{path}: holds no key (cut short); remove it, the next run makes one")
    return key


def _make_key(path: str) -> None:
    os.makedirs(os.path.dirname(path), mode=0o700, exist_ok=True)
    mine = f"{path}.{os.getpid()}"
    with contextlib.suppress(FileNotFoundError):
        os.remove(mine)
    try:
        with os.fdopen(os.open(mine, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), "w") as f:
            f.write(secrets.token_hex(32) + "\n")
        with contextlib.suppress(FileExistsError):  # another process of the run made it
            os.link(mine, path)  # atomic: whole or absent
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(mine)


def _derive(secret: bytes) -> bytes:
    return hashlib.sha256(b"umpjax-run-key\0" + secret).digest()


def mac(key: bytes, *words) -> str:
    return hmac.new(key, " ".join(map(str, words)).encode(), hashlib.sha256).hexdigest()


def _loopback(host: str) -> bool:
    try:
        found = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    except (OSError, UnicodeError):
        return False
    return bool(found) and all(
        ipaddress.ip_address(info[4][0].split("%")[0]).is_loopback for info in found
    )

"""The loopback hub's per-run secret: where the runner leaves it and how a controller reads it.

The runner's hub (``hil_runner.loop.hub``) answers only at ``ws://127.0.0.1:PORT/SECRET/``,
with a fresh secret per hub. A controller the runner spawns gets the secret in the
environment variable :data:`HUB_SECRET_ENV` (argv is world-readable in /proc, the
environment is not). For ``loopback:PORT`` -- the two-terminal flow, ``--controller
external`` -- the runner also writes it to :func:`default_secret_file`, mode 0600 in a 0700
folder of this user, and ``python -m controller --bus loopback:PORT`` reads it from there.

Both sides share this module so the file means the same thing everywhere; the file is
refused (one line, :class:`HubSecretError`) when another user owns it or could read it.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from .busspec import LOOPBACK_HOST, BusSpec, with_secret

if TYPE_CHECKING:
    import can

#: The spawned controller's secret (set by the runner for its own child only).
HUB_SECRET_ENV = "AHS2_HUB_SECRET"
APP_DIR = "ahs2-bench"
#: what ``secrets.token_urlsafe`` gives; anything else in the file is not ours
SECRET_RE = re.compile(r"[A-Za-z0-9_-]{32,128}")
_MAX_FILE_BYTES = 256


class HubSecretError(ValueError):
    """A secret file that must not be used (another owner, readable by others, garbage)."""


class HubSecretMissing(OSError):
    """No secret yet: the runner has not started its hub (callers may wait and retry)."""


class HubRefused(OSError):
    """The hub answered the WebSocket upgrade with an error (wrong secret, or it is full)."""


def secret_dir(env: Mapping[str, str] | None = None) -> Path:
    """``$XDG_RUNTIME_DIR/ahs2-bench`` (per user, tmpfs, gone at logout), else
    ``$XDG_CACHE_HOME`` or ``~/.cache``, ``/ahs2-bench``."""
    env = os.environ if env is None else env
    runtime = env.get("XDG_RUNTIME_DIR", "")
    if runtime and Path(runtime).is_absolute() and Path(runtime).is_dir():
        return Path(runtime) / APP_DIR
    cache = env.get("XDG_CACHE_HOME", "")
    base = Path(cache) if cache and Path(cache).is_absolute() else Path.home() / ".cache"
    return base / APP_DIR


def default_secret_file(port: int, env: Mapping[str, str] | None = None) -> Path:
    """Where the runner hosting ``loopback:PORT`` leaves the controller's secret."""
    return secret_dir(env) / f"hub-{port}.secret"


def tool_secret_file(controller_file: Path) -> Path:
    """Where the runner leaves the measurement tool's secret (an XCP master joining the run):
    beside the controller's, ``hub-PORT.tool.secret``."""
    return controller_file.with_name(controller_file.name.replace(".secret", ".tool.secret"))


def check_private(st: os.stat_result, path: Path, *, folder: bool) -> None:
    """Refuse what is not ours alone: a link, another type, another owner, group/other bits."""
    kind = "folder" if folder else "file"
    if stat.S_ISLNK(st.st_mode):
        raise HubSecretError(f"hub secret {kind} {path} is a symbolic link; refusing it")
    if not (stat.S_ISDIR(st.st_mode) if folder else stat.S_ISREG(st.st_mode)):
        raise HubSecretError(f"hub secret {kind} {path} is not a {kind}; refusing it")
    if st.st_uid != os.getuid():
        raise HubSecretError(
            f"hub secret {kind} {path} belongs to uid {st.st_uid}, not to you "
            f"(uid {os.getuid()}); refusing it"
        )
    if st.st_mode & 0o077:
        want = "0700" if folder else "0600"
        raise HubSecretError(
            f"hub secret {kind} {path} has mode {stat.S_IMODE(st.st_mode):04o}: others may "
            f"read it; it must be {want} (chmod {want[1:]} {path})"
        )


def private_folder(folder: Path) -> Path:
    """``folder``, created 0700 if missing, refused if it is not this user's alone."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(FileExistsError):
        os.mkdir(folder, 0o700)
    check_private(os.lstat(folder), folder, folder=True)
    return folder


def write_secret(path: Path, secret: str) -> None:
    """Write ``secret`` to ``path`` (0600, atomically: a reader sees the old or the new one)."""
    folder = private_folder(path.parent)
    if path.is_symlink():
        raise HubSecretError(f"hub secret file {path} is a symbolic link; refusing it")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".hub-", suffix=".tmp")  # mkstemp: 0600
    try:
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(secret + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def read_secret(path: Path) -> str:
    """The secret in ``path``; :class:`HubSecretMissing` if there is none yet."""
    try:
        check_private(os.lstat(path.parent), path.parent, folder=True)
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        raise HubSecretMissing(f"no hub secret at {path} (the runner writes it when its hub "
                               "starts)") from None
    except OSError as exc:
        raise HubSecretError(f"cannot read hub secret {path}: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as f:
        check_private(os.fstat(f.fileno()), path, folder=False)  # the file we opened, not a swap
        text = f.read(_MAX_FILE_BYTES + 1).decode("ascii", errors="replace").strip()
    if not SECRET_RE.fullmatch(text):
        raise HubSecretError(f"hub secret file {path} does not hold a hub secret")
    return text


def remove_secret(path: Path, secret: str) -> None:
    """Remove ``path`` if it still holds ``secret`` (a later runner's file stays)."""
    with contextlib.suppress(OSError, HubSecretError):
        if read_secret(path) == secret:
            path.unlink()


def find_secret(port: int, secret_file: Path | None = None,
                env: Mapping[str, str] | None = None) -> str:
    """The secret for the hub on ``port``: ``secret_file`` if named, else the environment
    (a runner's own child), else the default file. Read at every call: a new runner on the
    same port writes a new one."""
    env = os.environ if env is None else env
    if secret_file is not None:
        return read_secret(secret_file)
    from_env = env.get(HUB_SECRET_ENV, "")
    if from_env:
        if not SECRET_RE.fullmatch(from_env):
            raise HubSecretError(f"{HUB_SECRET_ENV} does not hold a hub secret")
        return from_env
    return read_secret(default_secret_file(port, env))


def connect(spec: BusSpec, secret_file: Path | None = None) -> can.BusABC:
    """Open ``spec``; for ``loopback:PORT`` with the hub's secret. OSErrors (no secret yet,
    no hub yet, refused) are worth a retry while the runner comes up; the rest are not."""
    import can

    if spec.hub_port is not None and spec.secret is None:
        spec = with_secret(spec, find_secret(spec.hub_port, secret_file))
    try:
        return can.Bus(**spec.bus_kwargs())
    except AssertionError as exc:  # python-can-remote's reaction to any non-101 answer
        if spec.interface != "remote":
            raise
        raise HubRefused(
            f"the hub on {LOOPBACK_HOST}:{spec.hub_port} refused this client ({exc}): a stale "
            "or wrong secret, or another controller already holds the hub"
        ) from None

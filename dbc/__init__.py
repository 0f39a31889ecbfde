"""The bench's DBC: the file, its loader and hash (codec, E2E and freshness in the submodules).

Nothing is read at import time; the first call of each function reads and caches.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import importlib.resources
import zlib
from pathlib import Path

import cantools
import cantools.database

from .errors import DbcError, DbcFileError

__all__ = ["DBC_NAME", "DbcError", "dbc_hash", "dbc_path", "load_database"]

DBC_NAME = "ahs2_bench.dbc"

_resources = contextlib.ExitStack()


@functools.lru_cache(maxsize=1)
def dbc_path() -> Path:
    """Path of the bench DBC shipped as package data."""
    res = importlib.resources.files(__name__).joinpath(DBC_NAME)
    if isinstance(res, Path):
        return res
    # Zipped install: materialise once for the life of the process.
    path = _resources.enter_context(importlib.resources.as_file(res))
    atexit.register(_resources.close)
    return Path(path)


def _resolve(path: str | Path | None) -> Path:
    return dbc_path() if path is None else Path(path)


@functools.lru_cache(maxsize=8)
def _load(path: Path) -> cantools.database.can.Database:
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except OSError as exc:
        raise DbcFileError(path, f"cannot read: {exc.strerror or exc}") from exc
    except cantools.database.UnsupportedDatabaseFormatError as exc:
        # cantools says 'DBC: "<problem>"'; keep the problem only.
        text = str(exc)
        if text.startswith('DBC: "') and text.endswith('"'):
            text = text[6:-1]
        raise DbcFileError(path, text) from exc
    except Exception as exc:  # any other parser failure is still "this file is malformed"
        raise DbcFileError(path, f"{type(exc).__name__}: {exc}") from exc
    if not isinstance(db, cantools.database.can.Database):
        raise DbcFileError(path, "not a CAN database")
    from .codec import check_database  # local import: codec imports this package

    try:
        check_database(db)
    except DbcError as exc:
        raise DbcFileError(path, str(exc)) from exc
    return db


def load_database(path: str | Path | None = None) -> cantools.database.can.Database:
    """Load (once per path) and check a DBC: cantools strict mode plus the bench conventions.

    Raises :class:`~dbc.errors.DbcFileError` (a :class:`DbcError`) with one line
    ``<file>: <problem>`` for a missing, malformed or non-conforming file. The returned
    database is shared between callers: do not mutate it.
    """
    return _load(_resolve(path).resolve())


@functools.lru_cache(maxsize=8)
def _hash(path: Path) -> int:
    try:
        return zlib.crc32(path.read_bytes()) & 0xFFFFFFFF
    except OSError as exc:
        raise DbcFileError(path, f"cannot read: {exc.strerror or exc}") from exc


def dbc_hash(path: str | Path | None = None) -> int:
    """CRC-32 (zlib) of the DBC file's bytes: what BenchDbcHash / HelloDbcHash carry."""
    return _hash(_resolve(path).resolve())

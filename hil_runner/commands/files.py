"""What ``--out`` means on every subcommand: the folder the command writes into."""

from __future__ import annotations

from pathlib import Path


def file_in(out: Path | None, name: str) -> Path:
    """The path of ``name`` under ``--out`` (created); ``None`` = the current folder.

    A command that writes one file also takes that file's own name (same suffix as
    ``name``), e.g. ``calibrate --out my_cal.toml``.
    """
    if out is None:
        return Path(name)
    if out.suffix == Path(name).suffix:
        out.parent.mkdir(parents=True, exist_ok=True)
        return out
    out.mkdir(parents=True, exist_ok=True)
    return out / name

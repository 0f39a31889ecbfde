"""The ``--max-...`` timing-limit options, shared by ``paper``, ``cycle`` and ``timing``."""

from __future__ import annotations

import argparse

from ..results.verdicts import INT_LIMITS, LIMITS


def add_limit_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "timing limits (a broken one: the run completes, then exit 3 with one line)"
    )
    for name, option, _key, what, unit in LIMITS:
        count = name in INT_LIMITS
        g.add_argument(
            option, dest=name, type=int if count else float, default=None,
            metavar="N" if count else "MS",
            help=f"exit 3 when a run's {what}{' (' + unit.strip() + ')' if unit else ''} "
            "is above this",
        )

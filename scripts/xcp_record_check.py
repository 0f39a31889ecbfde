"""CI: the calibration changes an ECU recorded in its exit line are exactly the ones given.

    python scripts/xcp_record_check.py ECU.log NAME=VALUE...

The line is ``controller: counters {json}`` (python -m controller and the C firmware ECU
alike); its ``xcp.calibration_changes`` must list each NAME once, accepted, with the new
VALUE, and nothing else. Exit 0 when so, 1 otherwise (what differs on one line).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

PREFIX = "controller: counters "


def main(argv: list[str]) -> int:
    log, *wanted = argv
    lines = [ln for ln in Path(log).read_text(errors="replace").splitlines()
             if ln.startswith(PREFIX)]
    if not lines:
        print(f"xcp record: {log} has no '{PREFIX}' line (did the ECU exit cleanly?)")
        return 1
    changes = json.loads(lines[-1][len(PREFIX):]).get("xcp", {}).get("calibration_changes")
    want = sorted((n, float(v)) for n, v in (w.split("=", 1) for w in wanted))
    got = sorted((c["characteristic"], float(c["new"])) for c in changes or []
                 if "rejected" not in c)
    print(f"xcp record in {log}: {changes}")
    if got != want:
        print(f"xcp record: want {want}, the ECU recorded {got}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

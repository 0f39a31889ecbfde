"""The eCVT-only reference run: a digest of every step record of a scripted run.

``tests/plant/data/ecvt_reference.json`` was written by this module (``python
tests/plant/ecvt_reference.py``) on the merge of the fixed gears with main 4b7f4e2 (the 60 kW
pack and the energy-conserving shifts), gears off, after checking that main's own plant gives
the same digest; test_model_gears.py reruns the
same commands on today's plant with ``fixed_gears`` off and on and requires the same digest. The
plant config is stored with the digest, so a later change of a default parameter does not
move the reference; regenerate it (with a commit message saying why) only when the eCVT
physics is meant to change.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import struct
import sys
from dataclasses import astuple
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

# this directory's conftest by path: a bare ``import conftest`` gets whichever conftest a
# pytest worker imported first (tests/hil_runner's, when both directories run together)
_spec = importlib.util.spec_from_file_location(
    "plant_tests_conftest", Path(__file__).resolve().parent / "conftest.py"
)
assert _spec is not None and _spec.loader is not None
_conftest = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_conftest)
HandController, run_cycle = _conftest.HandController, _conftest.run_cycle

from plant.config import PlantConfig  # noqa: E402
from plant.cycles import load_cycle  # noqa: E402
from plant.model import Plant  # noqa: E402

REFERENCE = Path(__file__).resolve().parent / "data" / "ecvt_reference.json"
CYCLES = (("udds", 200.0), ("hwfet", 200.0))


def _feed(h: Any, value: Any) -> None:
    if isinstance(value, bool):
        h.update(b"T" if value else b"F")
    elif isinstance(value, float):
        h.update(struct.pack("<d", value))  # bit-exact, NaN payload included
    elif isinstance(value, int):
        h.update(str(value).encode())
    else:
        h.update(str(value).encode())
    h.update(b"|")


def config_dict() -> dict[str, Any]:
    """The default config as TOML-shaped data (packaged-file fields left unset)."""
    d = PlantConfig.default().as_dict()
    return {
        k: ({kk: vv for kk, vv in v.items() if vv is not None} if isinstance(v, dict) else v)
        for k, v in d.items()
    }


def digest(config: PlantConfig) -> dict[str, str]:
    """sha256 over every field of every step record and the audit, per cycle."""
    out: dict[str, str] = {}
    for name, seconds in CYCLES:
        cycle = load_cycle(name, dt_s=config.control_period_s).truncated(seconds)
        plant = run_cycle(Plant(config, cycle), HandController(config))
        h = hashlib.sha256()
        for rec in plant._records:
            for value in astuple(rec):
                _feed(h, value)
        for value in astuple(plant.audit()):
            _feed(h, value)
        out[name] = h.hexdigest()
    return out


if __name__ == "__main__":
    cfg = config_dict()
    payload = {"config": cfg, "digest": digest(PlantConfig.from_dict(cfg))}
    REFERENCE.write_text(json.dumps(payload, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    print(payload["digest"])

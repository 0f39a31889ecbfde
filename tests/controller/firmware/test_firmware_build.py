"""The build generates the codec and tables from the DBC and the calibration it is given."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from firmware_build import make, need_toolchain
from test_firmware_core import random_case

from controller import ccore
from controller.calibration import Calibration
from controller.strategy import decide


@pytest.mark.slow
def test_library_follows_the_calibration_file(tmp_path: Path) -> None:
    need_toolchain()
    base = Calibration.load_default()
    cal = dataclasses.replace(base, ecms=dataclasses.replace(base.ecms, s_dis=1.35, s_chg=0.7))
    cal.save(tmp_path / "cal.toml")
    build = tmp_path / "build"
    err = make("lib", f"BUILD={build}", f"CALIBRATION={tmp_path / 'cal.toml'}")
    assert err is None, err
    stamp = json.loads((build / "gen" / "inputs.json").read_text())
    assert stamp["calibration"] == str((tmp_path / "cal.toml").resolve())
    assert stamp["calibration_content_hash"] == cal.content_hash
    core = ccore.CCore(build / "libahs2core.so")
    assert core.calibration_crc32 == cal.hash != base.hash
    with pytest.raises(ccore.CCoreError, match="built for calibration"):
        core.check_calibration(base)
    rng = np.random.default_rng(15)
    for k in range(300):
        inp, mem = random_case(rng, k)
        assert core.decide(inp, mem, cal, "ecms") == decide(inp, mem, cal, "ecms")
    # a second make with the same inputs regenerates nothing and rebuilds nothing
    before = {p: p.stat().st_mtime_ns for p in (build / "gen").iterdir()}
    assert make("lib", f"BUILD={build}", f"CALIBRATION={tmp_path / 'cal.toml'}") is None
    assert {p: p.stat().st_mtime_ns for p in (build / "gen").iterdir()} == before

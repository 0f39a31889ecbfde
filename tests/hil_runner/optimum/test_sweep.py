"""sweep: SPEC.toml validation (the runs on a Dask cluster: commands/test_sweep_command.py)."""

from __future__ import annotations

import pytest

from hil_runner.optimum.sweep import SweepSpecError, jobs_from_dict


def test_jobs_are_the_product() -> None:
    jobs = jobs_from_dict(
        {
            "sweep": {"cycles": ["ftp75", "hwfet"], "strategies": ["rb", "ecms"]},
            "parameters": {"s_factor": [0.9, 1.0, 1.1], "mass_kg": [1500, 1600]},
        }
    )
    # rb ignores s_factor: 2 cycles x 2 masses x (1 rb + 3 ecms)
    assert len(jobs) == 16


@pytest.mark.parametrize("data, word", [
    ({"sweep": {"cycles": ["ftp75"], "strategies": ["rb"], "colour": 1}}, "sweep.'colour'"),
    ({"sweep": {"cycles": ["ftp75"], "strategies": ["rb"]}, "parameters": {"mass": [1]}},
     "parameters.'mass'"),
    ({"sweeps": {}}, "'sweeps'"),
    ({"sweep": {"cycles": ["ftp75"], "strategies": ["fuzzy"]}}, "fuzzy"),
    ({"sweep": {"cycles": ["ftp75"]}}, "needs cycles and strategies"),
])  # fmt: skip
def test_bad_spec_is_one_line_error(data: dict, word: str) -> None:
    with pytest.raises(SweepSpecError) as ei:
        jobs_from_dict(data, "x.toml")
    msg = str(ei.value)
    assert word in msg and "x.toml" in msg and "\n" not in msg

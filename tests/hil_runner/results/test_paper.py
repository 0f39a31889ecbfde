from __future__ import annotations

import pytest

from hil_runner.results.metrics import composite_mpg
from hil_runner.results.paper import DpRow, comparison, dp_rows, dp_text, tables_text


def _run(strategy: str, cycle: str, mpg: float, bal: float | None) -> dict:
    return {
        "strategy": strategy,
        "cycle": cycle,
        "mpg": mpg,
        "mpg_balanced": bal,
        "soc_start": 0.55,
        "soc_end": 0.55,
        "nec_share": 0.001,
        "charge_balanced": True,
        "trace_misses": 0,
        "mg1_efficiency": 0.8,
        "mg2_efficiency": 0.8,
        "engine_low_eff_share": 0.3,
    }


@pytest.fixture
def summary() -> dict:
    s = {
        "runs": [
            _run("rb", "ftp75", 34.0, 34.0),
            _run("ecms", "ftp75", 38.0, 38.5),
            _run("rb", "hwfet", 33.0, 33.5),
            _run("ecms", "hwfet", 36.0, None),
        ]
    }
    s.update(comparison(s))
    return s


def test_composite_follows_the_epa_rule() -> None:
    assert composite_mpg(47, 39) == pytest.approx(43.0, abs=0.05)
    assert composite_mpg(51, 42) == pytest.approx(46.5, abs=0.05)


def test_comparison_skips_missing_balanced_figures(summary: dict) -> None:
    assert summary["composite"]["rb"] == pytest.approx(composite_mpg(34.0, 33.0))
    assert "ecms" not in summary["composite_balanced"]  # its highway run has no balanced MPG
    assert summary["improvement_balanced"]["city"] == pytest.approx(38.5 / 34.0 - 1)
    assert "highway" not in summary["improvement_balanced"]
    text = tables_text(summary)
    assert "| ours vs official | -29.2 % |" in text


def test_dp_table_shows_the_gap_to_the_optimum(summary: dict) -> None:
    summary["dp"] = [{"cycle": "ftp75", "mpg": 42.0, "rules": {"mpg": 40.0}}]
    assert dp_rows(summary) == [DpRow("ftp75", 42.0, 40.0, 38.5, 34.0)]
    text = dp_text(summary)
    # the rules cost 40/42, the one-step optimisation 38.5/40; ECMS and RB against the optimum
    assert "| ftp75 | 42.0 | 40.0 | 38.5 | 34.0 | -4.8 % | -3.7 % | -8.3 % | -19.0 % |" in text
    summary["dp"] = [{"cycle": "ftp75", "mpg": 42.0}]  # a summary from before the rule DP
    assert "| ftp75 | 42.0 | n/a | 38.5 | 34.0 | n/a | n/a | -8.3 % | -19.0 % |" in dp_text(summary)
    assert dp_text({"runs": []}) == ""

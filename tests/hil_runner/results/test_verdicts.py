import pytest

from hil_runner.results.verdicts import LimitError, TimingLimits, broken, judge

SUMMARY = {
    "timing": {
        "misses": 3,
        "commands_held": 0,
        "exec_p99_ms": 0.8,
        "exec_max_ms": 2.5,
        "rtt_p99_ms": None,
        "rtt_max_ms": None,
    }
}


def test_a_broken_limit_names_limit_measured_value_and_run():
    (v,) = judge("ftp75_rb", SUMMARY, TimingLimits(max_misses=0))
    assert v.status == "fail"
    line = v.line("runs/x/ftp75_rb")
    assert "--max-misses 0" in line and "deadline misses 3" in line
    assert "ftp75_rb" in line and "runs/x/ftp75_rb" in line


def test_limits_met_pass_and_unmeasured_skip():
    vs = judge("r", SUMMARY, TimingLimits(max_misses=3, max_exec_p99_ms=1.0, max_rtt_p99_ms=5))
    assert [v.status for v in vs] == ["pass", "pass", "skip"]
    assert broken(vs) == []
    assert "not measured" in vs[2].line()


def test_only_set_limits_are_judged():
    assert judge("r", SUMMARY, TimingLimits()) == []
    assert TimingLimits().empty and not TimingLimits(max_held=0).empty


def test_exec_max_over_limit_fails():
    (v,) = judge("r", SUMMARY, TimingLimits(max_exec_max_ms=2.0))
    assert v.status == "fail" and "2.5 ms" in v.line()


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_bad_limit_is_a_one_line_error_naming_the_option(bad):
    with pytest.raises(LimitError, match="--max-rtt-p99-ms"):
        TimingLimits(max_rtt_p99_ms=bad)

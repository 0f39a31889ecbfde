"""An external controller: strategy from its hello, calibration recorded or required, absences."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import can
import pytest

from dbc import dbc_hash
from dbc.codec import Codec
from hil_runner.errors import ControllerStartError
from hil_runner.loop.external import ExternalController

CODEC = Codec()


@pytest.fixture()
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    ch = f"ext-{uuid.uuid4().hex[:8]}"  # in-process virtual bus
    a = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    b = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
    yield a, b
    a.shutdown()
    b.shutdown()


def _say_hello(ecu: can.BusABC, strategy_id: int = 2, cal: int = 0x1234) -> None:
    ecu.send(CODEC.encode("CTRL_HELLO", {"HelloStrategyId": strategy_id,
                                         "HelloDbcHash": dbc_hash(),
                                         "HelloCalibrationHash": cal}))


def test_other_calibration_is_recorded_not_refused(pair: tuple[can.BusABC, can.BusABC]) -> None:
    bench, ecu = pair
    _say_hello(ecu)
    ext = ExternalController(hello_timeout_s=2.0)
    ext.begin(bench, CODEC, dbc_hash(), label="v", strategy=None, calibration_hash=0xABCD9999)
    s = ext.summary(0xABCD9999)
    assert s["strategy"] == "ecms" and s["calibration_hash"] == "1234"
    assert s["calibration_match"] is False
    assert s["peak_rss_mb"] is None and s["log"] is None and "did not start" in s["absent"]


def test_expected_calibration_is_required(pair: tuple[can.BusABC, can.BusABC]) -> None:
    bench, ecu = pair
    _say_hello(ecu)
    ext = ExternalController(hello_timeout_s=2.0, expect_calibration_hash=0x9999)
    with pytest.raises(ControllerStartError, match="carries calibration 1234, expected 9999"):
        ext.begin(bench, CODEC, dbc_hash(), label="v", strategy=None, calibration_hash=0x9999)


def test_a_run_for_another_strategy_is_refused(pair: tuple[can.BusABC, can.BusABC]) -> None:
    bench, ecu = pair
    _say_hello(ecu, strategy_id=1)
    with pytest.raises(ControllerStartError, match="runs rb .* the run asks for ecms"):
        ExternalController(hello_timeout_s=2.0).begin(
            bench, CODEC, dbc_hash(), label="v", strategy="ecms", calibration_hash=0)

from __future__ import annotations

from pathlib import Path

import can
import pytest

from controller.busspec import OFF_MACHINE_INTERFACES, BusSpecError, parse_bus_spec
from hil_runner.errors import BusOpenError
from hil_runner.loop.buses import (
    LoopbackHub,
    bus_endpoint,
    check_bus_name,
    open_bus,
    resolve_bus_name,
    vcan0_is_up,
)


def test_bare_vcan_name_means_socketcan() -> None:
    spec = parse_bus_spec("vcan0")
    assert (spec.interface, spec.channel) == ("socketcan", "vcan0")


def test_interface_channel_split_at_first_colon() -> None:
    spec = parse_bus_spec("remote:ws://127.0.0.1:5000/")
    assert (spec.interface, spec.channel) == ("remote", "ws://127.0.0.1:5000/")


@pytest.mark.parametrize("bad", ["", "nonsense", ":x", "pcan:"])
def test_bad_specs_are_rejected_with_a_hint(bad: str) -> None:
    with pytest.raises(BusSpecError):
        parse_bus_spec(bad)


def test_interfaces_that_leave_the_machine_are_flagged() -> None:
    # Parsing only: no bus is opened, nothing is sent.
    assert OFF_MACHINE_INTERFACES
    for name in OFF_MACHINE_INTERFACES:
        assert parse_bus_spec(f"{name}:239.74.163.2").leaves_machine
    assert not parse_bus_spec("vcan0").leaves_machine
    assert not parse_bus_spec("remote:ws://127.0.0.1:5000/").leaves_machine


def test_auto_never_picks_anything_but_vcan0_or_loopback() -> None:
    assert resolve_bus_name("auto") in ("vcan0", "loopback")
    assert resolve_bus_name("auto") == ("vcan0" if vcan0_is_up() else "loopback")


def test_vcan0_detection_reads_the_up_flag(tmp_path: Path) -> None:
    (tmp_path / "vcan0").mkdir()
    (tmp_path / "vcan0" / "flags").write_text("0x80\n")
    assert not vcan0_is_up(tmp_path)
    (tmp_path / "vcan0" / "flags").write_text("0xc1\n")
    assert vcan0_is_up(tmp_path)
    assert not vcan0_is_up(tmp_path / "missing")


def test_loopback_hub_binds_loopback_only_and_carries_frames() -> None:
    hub = LoopbackHub()
    try:
        assert hub._server.server_address[0] == "127.0.0.1"
        a, b = open_bus(hub.spec), open_bus(hub.spec)
        try:
            for i in range(20):
                a.send(can.Message(arbitration_id=0x100, data=bytes([i] * 8), is_extended_id=False))
            got = []
            for _ in range(20):
                m = b.recv(timeout=2.0)
                assert m is not None, "frame lost on the loopback hub"
                got.append(m.data[0])
            assert got == list(range(20))
        finally:
            a.shutdown()
            b.shutdown()
    finally:
        hub.close()


def test_opening_a_missing_bus_is_one_clear_line() -> None:
    with pytest.raises(BusOpenError) as exc, bus_endpoint("socketcan:nosuchcan9") as ep:
        assert ep is not None
        ep.open()
    assert "nosuchcan9" in str(exc.value) and "\n" not in str(exc.value)


def test_offline_has_no_endpoint() -> None:
    with bus_endpoint("offline") as ep:
        assert ep is None


def test_bus_names_are_checked_without_opening_anything() -> None:
    assert check_bus_name("offline") == "offline"
    assert check_bus_name("loopback") == "loopback"
    assert check_bus_name("pcan:PCAN_USBBUS1") == "pcan:PCAN_USBBUS1"  # not opened
    with pytest.raises(BusOpenError, match="nonsense"):
        check_bus_name("nonsense")

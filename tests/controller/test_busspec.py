"""``loopback:PORT``: the hub address both terminals can name (127.0.0.1 only)."""

from __future__ import annotations

import pytest

from controller.busspec import BusSpecError, loopback_spec, parse_bus_spec


def test_loopback_port_is_a_remote_client_of_127_0_0_1() -> None:
    spec = parse_bus_spec("loopback:47000")
    assert spec == loopback_spec(47000)
    assert (spec.interface, spec.channel, spec.hub_port) == (
        "remote", "ws://127.0.0.1:47000/", 47000)
    assert spec.bus_kwargs() == {"interface": "remote", "channel": "ws://127.0.0.1:47000/"}
    assert spec.label.startswith("loopback:47000 ") and not spec.leaves_machine


@pytest.mark.parametrize("bad", ["loopback:0", "loopback:65536", "loopback:http", "loopback:-1"])
def test_loopback_needs_a_port(bad: str) -> None:
    with pytest.raises(BusSpecError, match="loopback:PORT"):
        parse_bus_spec(bad)


def test_other_specs_have_no_hub_port() -> None:
    assert parse_bus_spec("vcan0").hub_port is None
    assert parse_bus_spec("remote:ws://127.0.0.1:5000/").hub_port is None

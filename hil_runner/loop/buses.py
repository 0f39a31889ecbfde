"""Bus selection for runs: ``offline``, ``loopback`` (embedded hub), ``vcan0``, any python-can bus.

``loopback`` starts the bench's hub (:mod:`.hub`: python-can-remote's protocol behind a
per-run secret) bound to 127.0.0.1 on an ephemeral port; the controller process connects to
it, the plant node (in the hub's process) attaches to its relay directly, so frames never
leave the machine and no root or kernel CAN is needed. ``auto`` picks
``vcan0`` when it is up, else ``loopback``.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from controller.busspec import BusSpec, BusSpecError, parse_bus_spec
from controller.hubsecret import default_secret_file

from ..errors import BusOpenError
from .hub import LoopbackHub, announce, attach_local

__all__ = ["BusEndpoint", "LoopbackHub", "bus_endpoint", "check_bus_name", "open_bus",
           "resolve_bus_name", "vcan0_is_up"]

log = logging.getLogger(__name__)



def vcan0_is_up(sys_net: Path = Path("/sys/class/net")) -> bool:
    """True when a ``vcan0`` link exists and is administratively up."""
    flags = sys_net / "vcan0" / "flags"
    try:
        return bool(int(flags.read_text().strip(), 16) & 0x1)
    except (OSError, ValueError):
        return False


def resolve_bus_name(name: str) -> str:
    """Resolve ``auto`` to ``vcan0`` or ``loopback``; other names pass through."""
    if name == "auto":
        return "vcan0" if vcan0_is_up() else "loopback"
    return name


def check_bus_name(name: str) -> str:
    """The resolved name, or one-line ``BusOpenError`` for a spec that cannot parse (no I/O
    beyond ``auto``'s look at /sys): checked before any work, not after the balance step."""
    resolved = resolve_bus_name(name)
    if resolved not in ("offline", "loopback"):
        try:
            parse_bus_spec(resolved)
        except BusSpecError as exc:
            raise BusOpenError(str(exc)) from exc
    return resolved


def probe_bus(resolved: str) -> None:
    """Open and close a bus the runner does not host (vcan0, an adapter) once, so one that
    cannot open fails in one line before any work; hub buses fail when the hub starts."""
    if resolved in ("offline", "loopback"):
        return
    spec = parse_bus_spec(resolved)
    if spec.hub_port is None:
        open_bus(spec).shutdown()


@dataclass(frozen=True)
class BusEndpoint:
    """Where a run's nodes connect: the spec for each client and the label for reports.

    ``controller``: the address of a controller the runner starts, where it differs from
    the bench's own (the loopback hub gives each its own secret)."""

    spec: BusSpec
    label: str
    controller: BusSpec | None = None

    @property
    def controller_spec(self) -> BusSpec:
        return self.spec if self.controller is None else self.controller

    def open(self) -> can.BusABC:
        return open_bus(self.spec)


def open_bus(spec: BusSpec) -> can.BusABC:
    """Open a python-can bus, turning any failure into one clear line. The bench's own
    client of a hub this process hosts attaches to it in-process."""
    local = attach_local(spec)
    if local is not None:
        return local
    try:
        return can.Bus(**spec.bus_kwargs())
    except Exception as exc:  # python-can raises many types (OSError, CanError, ImportError...)
        raise BusOpenError(f"cannot open CAN bus {spec.label}: {exc}") from exc


@contextlib.contextmanager
def bus_endpoint(name: str) -> Iterator[BusEndpoint | None]:
    """Yield the endpoint for ``name`` (None for ``offline``), starting/stopping a hub if needed."""
    resolved = resolve_bus_name(name)
    if resolved == "offline":
        yield None
        return
    if resolved == "loopback":
        hub = LoopbackHub()
        try:
            yield BusEndpoint(hub.spec, f"loopback (python-can-remote hub {hub.spec.channel})",
                              hub.controller_spec)
        finally:
            hub.close()
        return
    try:
        spec = parse_bus_spec(resolved)
    except BusSpecError as exc:
        raise BusOpenError(str(exc)) from exc
    if spec.hub_port is not None:
        # loopback:PORT: this side hosts the hub; the controller (another terminal) connects
        # with the secret the hub leaves in the file both sides know
        hub = LoopbackHub(spec.hub_port, secret_file=default_secret_file(spec.hub_port))
        announce(hub)
        try:
            yield BusEndpoint(hub.spec, spec.label, hub.controller_spec)
        finally:
            hub.close()
        return
    if spec.leaves_machine:
        log.warning("bus %s sends frames off this machine (you asked for it by name)", spec.label)
    yield BusEndpoint(spec, spec.label)

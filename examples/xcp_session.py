"""pyxcp as the XCP master of a bench run: upload, DAQ into an MF4, a DOWNLOAD mid-run.

Start a run whose spawned controller serves XCP, on a loopback hub with a port (the hub
leaves this tool's secret in a 0600 file beside the controller's)::

    hil-run a2l --out ahs2.a2l
    hil-run cycle ftp75 --strategy ecms --bus loopback:47200 --xcp --out runs/xcp &
    python examples/xcp_session.py --port 47200 --a2l ahs2.a2l --set ecms.s_dis=1.4 \\
        --mf4 runs/xcp-daq.mf4

On SocketCAN (``--bus vcan0``) it joins the bus directly, e.g. with the C firmware ECU
started as ``ahs2_ecu --bus vcan0 --strategy ecms --xcp`` and its A2L from the firmware build
(``controller/firmware/build/ahs2_ecu.a2l``).

It connects, UPLOADs ``tables.batt_voc`` and compares it with the calibration file,
measures the equivalence factor and the chosen engine point by DAQ on the control-step
event, DOWNLOADs each ``--set`` after ``--steps`` DAQ samples, measures as many again,
writes the samples to an MF4 (asammdf) and prints one JSON line. The run's run.json then
lists the change under ``xcp.calibration_changes`` (step, characteristic, old, new).
Addresses come from the A2L (pya2ldb); see docs/xcp.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import struct
import sys
import time
from pathlib import Path
from typing import Any

import can
from pyxcp.config import create_application_from_config
from pyxcp.daq_stim import DaqList, DaqOnlinePolicy
from pyxcp.master import Master

from controller.busspec import loopback_spec
from controller.calibration import Calibration
from controller.hubsecret import connect, default_secret_file, tool_secret_file
from dbc.codec import Codec

#: what the DAQ list measures (A2L MEASUREMENT names) and their pyxcp types
DAQ = (("step", "U32"), ("strategy.s_dis", "F32"), ("strategy.cost_gps", "F32"),
       ("chosen.engine_speed_rpm", "F32"), ("chosen.engine_torque_nm", "F32"),
       ("chosen.engine_on", "U8"), ("in.soc", "F32"))
TYPES = {"FLOAT64_IEEE": "<d", "FLOAT32_IEEE": "<f", "SLONG": "<i", "ULONG": "<I",
         "UBYTE": "<B", "SWORD": "<h", "UWORD": "<H"}


class Samples(DaqOnlinePolicy):
    """Each DAQ sample as a dict (pyxcp packs the entries in its own order: headers say)."""

    def __init__(self, daq_lists: list[DaqList]) -> None:
        super().__init__(daq_lists)
        self.rows: list[dict[str, Any]] = []

    def initialize(self) -> None:  # pyxcp's hooks; nothing to open
        pass

    def finalize(self) -> None:
        pass

    def on_daq_list(self, n: int, t0: int, t1: int, payload: list[Any]) -> None:
        names = [h[0] for h in self.daq_lists[n].headers]
        self.rows.append(dict(zip(names, payload, strict=True)))


def a2l_objects(path: Path) -> dict[str, tuple[int, str]]:
    """name -> (address, A2L data type) of every CHARACTERISTIC and MEASUREMENT."""
    import pya2l
    from pya2l import model

    s = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    try:
        out = {m.name: (m.ecu_address.address, m.datatype) for m in s.query(model.Measurement)}
        for c in s.query(model.Characteristic):
            layout = s.query(model.RecordLayout).filter(model.RecordLayout.name == c.deposit).one()
            out[c.name] = (c.address, layout.fnc_values.datatype)
        return out
    finally:
        s.close()


def open_tool_bus(port: int, wait_s: float) -> can.BusABC:
    """The run's bus as its measurement tool (the hub's tool secret, waited for)."""
    path = tool_secret_file(default_secret_file(port))
    t_end = time.monotonic() + wait_s
    while True:
        try:
            return connect(loopback_spec(port), path)
        except OSError:
            if time.monotonic() > t_end:
                raise
            time.sleep(0.1)


def wait_for_controller(bus: can.BusABC, wait_s: float) -> None:
    """Until the controller's own frames are on the bus: a CONNECT sent before it has
    joined goes unanswered, and pyxcp gives up its transport after two timeouts."""
    codec = Codec()
    t_end = time.monotonic() + wait_s
    while time.monotonic() < t_end:
        msg = bus.recv(timeout=0.2)
        if msg is None or msg.is_extended_id:
            continue
        name = codec.name_of(msg.arbitration_id)
        if name is not None and name.startswith("CTRL_"):
            return
    raise TimeoutError(f"no controller frame on the run's bus within {wait_s} s")


def xcp_connect(x: Master, wait_s: float) -> None:
    """CONNECT until the controller answers (it starts after the hub)."""
    t_end = time.monotonic() + wait_s
    while True:
        try:
            x.connect()
            return
        except Exception:
            if time.monotonic() > t_end:
                raise
            time.sleep(0.1)


def download(x: Master, address: int, data: bytes) -> None:
    """SET_MTA, then DOWNLOADs of at most 6 bytes, each answered (standard mode).

    pyxcp's ``push`` sends all but the last chunk in block mode and waits for no answer;
    a slave without master block mode (this one) answers each, and the answers would then
    be taken for those of the next commands."""
    x.setMta(address)
    for k in range(0, len(data), 6):
        x.download(data[k:k + 6])


def wait_rows(samples: Samples, n: int, wait_s: float) -> None:
    t_end = time.monotonic() + wait_s
    while len(samples.rows) < n:
        if time.monotonic() > t_end:
            raise TimeoutError(f"{len(samples.rows)} DAQ samples in {wait_s} s, wanted {n}")
        time.sleep(0.01)


def write_mf4(rows: list[dict[str, Any]], path: Path) -> None:
    import numpy as np
    from asammdf import MDF, Signal

    steps = np.array([r["step"] for r in rows], dtype=np.float64)
    t = steps * 0.1  # the step's time on the cycle, s
    mdf = MDF(version="4.10")
    units = {"chosen.engine_speed_rpm": "rpm", "chosen.engine_torque_nm": "Nm",
             "strategy.cost_gps": "g/s"}
    mdf.append([Signal(np.array([r[name] for r in rows]), t, name=name,
                       unit=units.get(name, "")) for name, _ in DAQ])
    mdf.save(path, overwrite=True)


def run_session(args: argparse.Namespace) -> dict[str, Any]:
    saved, sys.argv = sys.argv, sys.argv[:1]  # pyxcp reads sys.argv as its own options
    try:
        return _session(args)
    finally:
        sys.argv = saved


def _session(args: argparse.Namespace) -> dict[str, Any]:
    objects = a2l_objects(args.a2l)
    cal = Calibration.load(args.calibration) if args.calibration else Calibration.load_default()
    app = create_application_from_config({"Transport": {"CAN": {
        "can_id_master": args.cmd_id, "can_id_slave": args.res_id,
        "max_dlc_required": True}}}, log_level=logging.WARNING)
    # s per command: the controller answers between steps, which a loaded machine stretches
    app.transport.timeout = 2.0
    daq = [DaqList(name="step", event_num=0, stim=False, enable_timestamps=False,
                   measurements=[(n, objects[n][0], 0, t) for n, t in DAQ],
                   priority=0, prescaler=1)]
    samples = Samples(daq)
    channel = getattr(args, "bus", None)
    bus = (can.Bus(interface="socketcan", channel=channel.removeprefix("socketcan:"))
           if channel else open_tool_bus(args.port, args.wait_s))
    out: dict[str, Any] = {}
    try:
        wait_for_controller(bus, args.wait_s)
        with Master("can", config=app, policy=samples, transport_layer_interface=bus) as x:
            xcp_connect(x, args.wait_s)
            addr, _ = objects["tables.batt_voc"]
            raw = cal.tables.batt_voc.raw
            x.setMta(addr)
            got = struct.unpack(f"<{len(raw)}H", x.fetch(2 * len(raw)))
            out["upload_equals_calibration"] = got == raw
            samples.setup()
            samples.start()
            wait_rows(samples, args.steps, args.wait_s)
            # the last step seen before the first DOWNLOAD (read after it, pyxcp's receiver
            # may already have the sample of the step the change took effect at)
            before = samples.rows[-1]["step"]
            for item in args.set:
                name, value = item.split("=", 1)
                addr, dtype = objects[name]
                download(x, addr, struct.pack(TYPES[dtype], float(value)))
            out["downloaded_after_step"] = before
            wait_rows(samples, 2 * args.steps, args.wait_s)
            samples.stop()
            x.disconnect()
    finally:
        with contextlib.suppress(OSError):  # pyxcp may have closed it already
            bus.shutdown()
    out["daq_samples"] = len(samples.rows)
    out["s_dis_first_last"] = [samples.rows[0]["strategy.s_dis"],
                               samples.rows[-1]["strategy.s_dis"]]
    if args.mf4 is not None:
        write_mf4(samples.rows, args.mf4)
        out["mf4"] = str(args.mf4)
    out["rows"] = samples.rows if args.rows else None
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--port", type=int, help="the run's loopback:PORT")
    where.add_argument("--bus", help="a SocketCAN interface instead (vcan0, socketcan:IFACE), "
                       "e.g. the C firmware ECU's ahs2_ecu --xcp")
    p.add_argument("--a2l", type=Path, required=True, help="from 'hil-run a2l --out FILE'")
    p.add_argument("--calibration", type=Path, default=None,
                   help="the calibration the run uses (default: the shipped one)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="DOWNLOAD a scalar characteristic mid-run (repeatable)")
    p.add_argument("--steps", type=int, default=100, help="DAQ samples before the DOWNLOAD "
                   "and after it (default 100)")
    p.add_argument("--mf4", type=Path, default=None, help="write the DAQ samples here")
    p.add_argument("--cmd-id", type=lambda s: int(s, 0), default=0x6F0)
    p.add_argument("--res-id", type=lambda s: int(s, 0), default=0x6F1)
    p.add_argument("--wait-s", type=float, default=30.0,
                   help="how long to wait for the hub, the controller and the samples")
    p.add_argument("--rows", action="store_true", help="also print every DAQ sample")
    args = p.parse_args(argv)
    print(json.dumps(run_session(args)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``hil-run a2l``: the A2L parses with pya2ldb and holds every calibration value and internal."""

from __future__ import annotations

from pathlib import Path

import pya2l
import pytest
from pya2l import model

from controller.calibration import Calibration
from controller.xcp.memory import CalibrationPage, MeasurementArea
from dbc import load_database
from hil_runner.cli import main


@pytest.fixture(scope="module")
def parsed(tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201 - a pya2l session
    out = tmp_path_factory.mktemp("a2l") / "ahs2.a2l"
    assert main(["a2l", "--out", str(out), "--quiet"]) == 0
    session = pya2l.import_a2l(str(out), in_memory=True, progress_bar=False,
                               loglevel="ERROR")
    yield out, session
    session.close()


def test_every_calibration_item_is_a_characteristic_at_its_address(parsed) -> None:  # noqa: ANN001
    _, s = parsed
    cal = Calibration.load_default()
    chars = {c.name: c for c in s.query(model.Characteristic).all()}
    page = CalibrationPage(cal)
    assert set(chars) == {it.name for it in page.items}
    for it in page.items:
        c = chars[it.name]
        assert c.address == it.address, it.name
        assert c.lowerLimit <= c.upperLimit
    # every section field of the calibration is on the page (nothing is left out)
    assert "ecms.soc_ref" in chars and "aecms.ki" in chars and "rb.engine_torque_nm" in chars
    assert chars["control_period_s"].read_only is not None


def test_tables_carry_their_fixed_point_conversion_and_axes(parsed) -> None:  # noqa: ANN001
    _, s = parsed
    cal = Calibration.load_default()
    for name, t in cal.tables.items():
        c = s.query(model.Characteristic).filter(
            model.Characteristic.name == f"tables.{name}").one()
        assert c.type == ("MAP" if hasattr(t, "y") else "CURVE")
        cm = s.query(model.CompuMethod).filter(model.CompuMethod.name == c.conversion).one()
        assert cm.conversionType == "LINEAR"
        assert (cm.coeffs_linear.a, cm.coeffs_linear.b) == (t.scale, t.offset)
        axes = [t.x, t.y] if hasattr(t, "y") else [t.x]
        got = [(a.maxAxisPoints, a.fix_axis_par_dist.offset, a.fix_axis_par_dist.distance)
               for a in c.axis_descr]
        assert got == [(ax.n, ax.x0, ax.spacing_raw) for ax in axes]


def test_every_internal_and_input_is_a_measurement(parsed) -> None:  # noqa: ANN001
    _, s = parsed
    meas = {m.name: m for m in s.query(model.Measurement).all()}
    for it in MeasurementArea().items:
        assert meas[it.name].ecu_address.address == it.address
    for name in ("strategy.s_dis", "strategy.cost_gps", "strategy.candidates_evaluated",
                 "strategy.aecms_integral", "chosen.engine_speed_rpm", "in.soc"):
        assert name in meas


def test_the_xcp_ids_are_the_dbc_ones(parsed) -> None:  # noqa: ANN001
    out, _ = parsed
    db = load_database()
    text = Path(out).read_text()
    for name in ("XCP_CMD", "XCP_RES"):
        assert f"0x{db.get_message_by_name(name).frame_id:X}" in text


def test_out_must_be_an_a2l_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["a2l", "--out", str(tmp_path / "x.txt")]) == 2
    assert "ends in .a2l" in capsys.readouterr().err

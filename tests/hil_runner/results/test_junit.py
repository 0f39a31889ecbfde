import xml.etree.ElementTree as ET

from hil_runner.results.junit import Case, Suite, to_xml, write_junit


def test_counts_and_children(tmp_path):
    suites = [
        Suite(
            "ftp75_rb",
            [
                Case("completed", "hil_run.ftp75_rb"),
                Case("max_misses", "hil_run.ftp75_rb", failure="misses 4 > limit 0"),
                Case("charge_balanced", "hil_run.ftp75_rb", error="run ended early"),
                Case("rtt_p99", "hil_run.ftp75_rb", skipped="offline run has no round trip"),
            ],
        )
    ]
    path = tmp_path / "sub" / "j.xml"
    write_junit(path, suites)
    root = ET.parse(path).getroot()
    assert root.tag == "testsuites"
    assert (root.get("tests"), root.get("failures"), root.get("errors"), root.get("skipped")) == (
        "4", "1", "1", "1"
    )
    cases = {tc.get("name"): tc for tc in root.iter("testcase")}
    assert cases["max_misses"].find("failure").get("message") == "misses 4 > limit 0"
    assert cases["completed"].find("failure") is None
    assert cases["rtt_p99"].find("skipped") is not None


def test_passed_property():
    assert Case("a", "b").passed
    assert not Case("a", "b", failure="x").passed
    assert not Case("a", "b", error="x").passed
    assert Case("a", "b", skipped="n/a").passed


def test_escapes_markup():
    text = to_xml([Suite("s", [Case("c<&>", "k", failure='"quoted" <x>')])])
    root = ET.fromstring(text.split("\n", 1)[1])
    assert root.find(".//failure").get("message") == '"quoted" <x>'

"""JUnit XML for CI systems: one ``<testcase>`` per run and check, failures with one line.

Jenkins, GitLab and GitHub test reporters all read the same small subset of the
format (``testsuites`` > ``testsuite`` > ``testcase`` with ``failure`` / ``skipped``
/ ``error`` children); this module writes exactly that subset and nothing more.
The file is written atomically, so a CI step that reads it never sees half of it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .atomic import write_text_atomic


@dataclass(frozen=True)
class Case:
    """One check: passed unless ``failure``, ``error`` or ``skipped`` says otherwise."""

    name: str
    classname: str
    time_s: float = 0.0
    failure: str | None = None  #: the check ran and its verdict is "no" (one line)
    error: str | None = None  #: the check could not run (e.g. the run ended early)
    skipped: str | None = None  #: the check does not apply (why, one line)
    output: str = ""  #: measured figures, shown by CI as the case's stdout

    @property
    def passed(self) -> bool:
        return self.failure is None and self.error is None


@dataclass(frozen=True)
class Suite:
    name: str
    cases: Sequence[Case] = field(default_factory=tuple)


def to_xml(suites: Iterable[Suite]) -> str:
    root = ET.Element("testsuites")
    totals = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
    for suite in suites:
        counts = {
            "tests": len(suite.cases),
            "failures": sum(c.failure is not None for c in suite.cases),
            "errors": sum(c.error is not None for c in suite.cases),
            "skipped": sum(c.skipped is not None for c in suite.cases),
        }
        for k, v in counts.items():
            totals[k] += v
        attrib = {"name": suite.name, "time": f"{sum(c.time_s for c in suite.cases):.3f}"}
        attrib.update({k: str(v) for k, v in counts.items()})
        el = ET.SubElement(root, "testsuite", attrib)
        for case in suite.cases:
            tc = ET.SubElement(
                el, "testcase", name=case.name, classname=case.classname, time=f"{case.time_s:.3f}"
            )
            if case.failure is not None:
                ET.SubElement(tc, "failure", message=case.failure).text = case.failure
            if case.error is not None:
                ET.SubElement(tc, "error", message=case.error).text = case.error
            if case.skipped is not None:
                ET.SubElement(tc, "skipped", message=case.skipped)
            if case.output:
                ET.SubElement(tc, "system-out").text = case.output
    for k, v in totals.items():
        root.set(k, str(v))
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_junit(path: Path, suites: Iterable[Suite]) -> None:
    """Write ``suites`` to ``path`` atomically (parent folders are created)."""
    write_text_atomic(path, to_xml(suites))

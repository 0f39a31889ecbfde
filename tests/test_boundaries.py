"""The architecture's one rule: controller and plant know each other only through the DBC."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FORBIDDEN = {
    "controller": {"plant", "hil_runner"},
    "plant": {"controller", "hil_runner"},
    "dbc": {"plant", "controller", "hil_runner"},
}


def imported_top_levels(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_does_not_import_across_the_boundary(package: str) -> None:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no python files found in {package}/"
    offenders = {
        str(f.relative_to(ROOT)): sorted(imported_top_levels(f) & FORBIDDEN[package]) for f in files
    }
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"{package}/ imports across the DBC boundary: {offenders}"


def test_checker_detects_a_forbidden_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import os\nfrom plant.model import Plant\n")
    assert "plant" in imported_top_levels(bad)


# ----------------------------------------------------------------- inside hil_runner
# One folder per job; imports run one way, top to bottom (docs/architecture.md):
#   cli -> commands -> optimum -> loop -> results -> errors
#                   -> report  ------->  results
#                   -> calibrate (optimum uses it too)
# A new folder (a conformance suite, say) gets its own line here before it may import anything.
HIL_ALLOWED: dict[str, set[str]] = {
    "cli": {"commands", "report", "loop", "errors"},
    "commands": {"optimum", "report", "loop", "results", "calibrate", "errors"},
    "optimum": {"loop", "results", "calibrate", "errors"},
    "report": {"results", "errors"},
    "loop": {"results", "errors"},
    "results": {"errors"},
    "calibrate": {"errors"},
    "errors": set(),
    "__init__": set(),
}
#: the only modules that may sit directly in hil_runner/ (the CLI and package files)
HIL_TOP_LEVEL = {"__init__.py", "__main__.py", "cli.py", "errors.py"}
MAX_TOP_LEVEL = 8
MAX_FUNCTION_LINES = 100


def hil_part(path: Path, root: Path) -> str:
    """The job a file of hil_runner/ belongs to: its folder, or its module name at the top."""
    rel = path.relative_to(root / "hil_runner")
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def hil_parts_imported(path: Path, root: Path) -> set[str]:
    """The hil_runner parts (folders or top modules) a file imports, relative imports resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = list(path.relative_to(root).with_suffix("").parts[:-1])  # e.g. hil_runner, loop
    targets: list[list[str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets += [alias.name.split(".") for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = base + (node.module.split(".") if node.module else [])
            if node.module:
                targets.append(mod)
            else:  # from . import x, y: the names are modules of that package
                targets += [mod + [alias.name] for alias in node.names]
    return {t[1] for t in targets if len(t) > 1 and t[0] == "hil_runner"}


def hil_wrong_way(root: Path) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for f in sorted((root / "hil_runner").rglob("*.py")):
        part = hil_part(f, root)
        allowed = HIL_ALLOWED.get(part)
        got = hil_parts_imported(f, root) - {part}
        bad = sorted(got) if allowed is None else sorted(got - allowed)
        if bad or allowed is None:
            out[str(f.relative_to(root))] = bad or [f"'{part}' has no place in HIL_ALLOWED"]
    return out


def test_hil_runner_imports_flow_one_way() -> None:
    assert hil_wrong_way(ROOT) == {}, "hil_runner imports against the layer order"


def test_hil_runner_top_level_holds_only_the_cli_and_package_files() -> None:
    top = {p.name for p in (ROOT / "hil_runner").glob("*.py")}
    assert top <= HIL_TOP_LEVEL and len(top) <= MAX_TOP_LEVEL, sorted(top - HIL_TOP_LEVEL)
    folders = {p.name for p in (ROOT / "hil_runner").iterdir() if (p / "__init__.py").exists()}
    assert folders <= set(HIL_ALLOWED), f"folders without a place in the order: {folders}"


def long_functions(package: Path, limit: int) -> list[str]:
    found = []
    for f in sorted(package.rglob("*.py")):
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > limit:
                    found.append(f"{f.relative_to(package.parent)}:{node.lineno} {node.name} {n}")
    return found


def test_no_hil_runner_function_is_over_100_lines() -> None:
    assert long_functions(ROOT / "hil_runner", MAX_FUNCTION_LINES) == []


def test_layout_checkers_detect_a_violation(tmp_path: Path) -> None:
    pkg = tmp_path / "hil_runner"
    for folder in ("results", "loop"):
        (pkg / folder).mkdir(parents=True)
        (pkg / folder / "__init__.py").write_text("")
    (pkg / "results" / "bad.py").write_text(
        "from ..loop.session import run_cycle\nfrom .. import errors\n"
    )
    (pkg / "loop" / "ok.py").write_text("from ..results import metrics\nfrom . import canlog\n")
    (pkg / "stray").mkdir()
    (pkg / "stray" / "x.py").write_text("import hil_runner.cli\n")
    assert hil_parts_imported(pkg / "results" / "bad.py", tmp_path) == {"loop", "errors"}
    assert hil_wrong_way(tmp_path) == {
        "hil_runner/results/bad.py": ["loop"],
        "hil_runner/stray/x.py": ["cli"],
    }
    (pkg / "long.py").write_text("def f():\n" + "    x = 1\n" * 100)
    assert long_functions(pkg, 100) == ["hil_runner/long.py:1 f 101"]

"""hil-run dp: free and rule-constrained, each into its own run folder, with a teaching help."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from hil_runner.commands.dp import add_dp_parser


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    add_dp_parser(parser.add_subparsers(dest="command"))
    return parser


def test_dp_rules_paper_writes_its_folder_and_checks_the_rules(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["dp", "ftp75", "--rules", "paper", "--duration-s", "40", "--out", str(tmp_path)]
    args = _parser().parse_args(argv)
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert out.startswith("dp_rules ftp75: ") and "rule check on the re-simulated states" in out
    info = json.loads((tmp_path / "ftp75_dp_rules" / "run.json").read_text())
    assert info["dp"]["rules"] == "paper"
    assert not (tmp_path / "ftp75_dp").exists()


def test_dp_help_says_what_the_rules_split(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        _parser().parse_args(["dp", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--rules {none,paper}" in text
    assert "what the rules cost" in text and "one-step optimisation costs" in text

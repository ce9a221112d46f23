"""`modarm library`: the module table; `modarm library import`: imported and skipped modules."""

from __future__ import annotations

import argparse

import pytest
from helpers import DATA

from modarm_jax.cli import library_cmds, main
from modarm_jax.errors import LibraryError

FIXTURE = DATA / "timor_modules.json"


def test_library_lists_all_modules(capsys):
    assert main(["library"]) == 0
    out = capsys.readouterr().out
    for name in ("base_flange", "shoulder", "elbow", "wrist", "gripper", "bend_90"):
        assert name in out
    assert "-160..+160" in out and "13 modules" in out


def test_cli_prints_imported_and_skipped(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="modarm library")
    library_cmds.add_import_parser(parser.add_subparsers(dest="sub", required=True))
    args = parser.parse_args(["import", str(FIXTURE), "--out", str(tmp_path / "a"),
                              "--skip-unsupported"])  # fmt: skip
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "imported 7 modules" in out and "powerball_pb" in out and "PowerBall PB" in out
    assert "skipped 2 unsupported modules" in out
    assert "'Linear Axis' (ID 600)" in out and "prismatic" in out and "'T Hub' (ID 700)" in out
    args = parser.parse_args(["import", str(FIXTURE), "--out", str(tmp_path / "b")])
    with pytest.raises(LibraryError, match="--skip-unsupported"):
        args.func(args)

"""`modarm sweep`: the parser wiring, a bad grid file exits 2 with its message, and --dry-run
prints the plan without training."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
from helpers import ROOT

from modarm_jax.cli import main, sweep_cmd

TINY = ROOT / "experiments/sweeps/tiny.toml"


def _grid(tmp_path: Path, text: str, name: str = "g.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_add_parser_wires_the_sweep_command_into_a_cli():
    p = argparse.ArgumentParser()
    p.add_argument("--library")
    sweep_cmd.add_parsers(p.add_subparsers(dest="command"))
    args = p.parse_args(["--library", "L", "sweep", "g.toml", "--backend", "ray", "--address",
                         "auto", "--block", "4"])  # fmt: skip
    assert args.func is sweep_cmd.cmd_sweep and args.grid == "g.toml" and args.library == "L"
    assert args.backend == "ray" and args.address == "auto" and args.block == 4


@pytest.mark.bad_input
def test_cli_bad_grid_exits_2_with_the_message(tmp_path, capsys):
    path = _grid(tmp_path, '[grid]\nalgo = ["sarsa"]\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "modarm: error:" in err and "algo = 'sarsa'" in err and "g.toml" in err
    assert not (tmp_path / "out").exists()


def test_dry_run_prints_the_plan_and_trains_nothing(tmp_path, capsys):
    assert main(["sweep", str(TINY), "--out", str(tmp_path / "o"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "4 points" in out and "2 block(s) of 2" in out
    assert not (tmp_path / "o").exists()

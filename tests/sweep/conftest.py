"""Fixtures of the sweep tests: grid files written to a temporary folder, the tiny grid
(experiments/sweeps/tiny.toml: the tiny preset on the bundled library, 2 blocks of 2 points),
one local run of it shared by the end-to-end tests (its compiled programs go to a persistent
compilation cache that the Ray workers load instead of compiling again) and the point records
of a results folder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import ROOT

from modarm_jax.sweep import load_sweep, run_sweep

TINY = ROOT / "experiments/sweeps/tiny.toml"


def _quiet(_msg: str) -> None:
    pass


@pytest.fixture
def write_grid(tmp_path):
    """write_grid(text, name="g.toml"): the path of a grid file with that text."""

    def write(text: str, name: str = "g.toml") -> Path:
        path = tmp_path / name
        path.write_text(text)
        return path

    return write


@pytest.fixture(scope="session")
def tiny_grid() -> Path:
    return TINY


@pytest.fixture(scope="session")
def run_tiny():
    """run_tiny(out, sweep=None, **kw): run_sweep of the tiny grid (or `sweep`) into out,
    quietly."""

    def run(out: Path, sweep=None, **kw):
        sw = load_sweep(TINY) if sweep is None else sweep
        return run_sweep(sw, out, progress=False, log=_quiet, **kw)

    return run


@pytest.fixture(scope="session")
def local_run(tmp_path_factory, run_tiny):
    base = tmp_path_factory.mktemp("sweep")
    cache = base / "jax_cache"
    res = run_tiny(base / "local", compile_cache=cache)
    return res, cache


@pytest.fixture(scope="session")
def records():
    """records(out): {id: record} of the points finished in the results folder out."""

    def read(out: Path) -> dict[str, dict]:
        return {p.stem: json.loads(p.read_text()) for p in (out / "points").glob("*.json")}

    return read

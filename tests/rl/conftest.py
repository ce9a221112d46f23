"""Shared fixtures of the training tests: one `modarm train` run with the `tiny` preset
(ddqn_per, seed 0) on the tiny library of tests/urdfs.py, so the training loop compiles once."""

from __future__ import annotations

import pytest

from modarm_jax.cli import main

ALGO = "ddqn_per"


def train_cli(lib_path, out, *extra):
    """`modarm --library LIB train --preset tiny --algo ALGO --seed 0 --out OUT ...` in process."""
    return main(["--library", str(lib_path), "train", "--preset", "tiny", "--algo", ALGO,
                 "--seed", "0", "--out", str(out), "--no-progress", *extra])  # fmt: skip


@pytest.fixture(scope="session")
def train():
    """train_cli, for the test files."""
    return train_cli


@pytest.fixture(scope="session")
def full_run(tiny_library, tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    assert train_cli(tiny_library.path, out) == 0
    return out

"""Shared fixtures: the bundled library, a tiny test library, and the --runslow / --runperf
switches (tests marked `slow` or `perf` are skipped by default; `make test-all` runs them)."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import pytest
from helpers import ROOT

# one persistent compilation cache for this test session (hermetic: a fresh folder each run),
# shared by the in-process tests and the CLI subprocesses they start
if "MODARM_CACHE_DIR" not in os.environ:
    os.environ["MODARM_CACHE_DIR"] = tempfile.mkdtemp(prefix="modarm-test-xla-")
    atexit.register(shutil.rmtree, os.environ["MODARM_CACHE_DIR"], ignore_errors=True)


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run slow tests")
    parser.addoption(
        "--runperf", action="store_true", default=False, help="run checks of compiled programs"
    )


def pytest_collection_modifyitems(config, items):
    for marker in ("slow", "perf"):
        if config.getoption(f"--run{marker}"):
            continue
        skip = pytest.mark.skip(reason=f"{marker}: run with --run{marker} (make test-all)")
        for item in items:
            if marker in item.keywords:
                item.add_marker(skip)


@pytest.fixture(scope="session")
def library():
    from modarm_jax.library import load_library

    return load_library(ROOT / "library")


@pytest.fixture(scope="session")
def tiny_library(tmp_path_factory):
    from urdfs import write_library

    from modarm_jax.library import load_library

    return load_library(write_library(tmp_path_factory.mktemp("tiny")))


@pytest.fixture
def no_jit(monkeypatch):
    """workspace_map fails the test if it compiles anything (inputs must be checked first)."""
    from modarm_jax.reach import sharding, workspace_maps

    def boom(*a, **k):
        raise AssertionError("compiled before the input was checked")

    monkeypatch.setattr(sharding, "chunk_program", boom)
    monkeypatch.setattr(workspace_maps, "cached_chain", boom)


@pytest.fixture
def no_work(monkeypatch, no_jit):
    """The call under test must refuse its input before a solver, search or training program
    runs (the small key programs may run)."""
    from modarm_jax import program_cache
    from modarm_jax.reach import evaluation
    from modarm_jax.rl import learner

    def boom(*a, **k):
        raise AssertionError("reached the work before the input was checked")

    real_call = program_cache.call

    def call(name, *a, **k):
        if name in ("reach_batch", "ik_solve", "q_values"):
            boom()
        return real_call(name, *a, **k)

    monkeypatch.setattr(program_cache, "call", call)
    monkeypatch.setattr(evaluation, "solve_on_host", boom)
    monkeypatch.setattr(learner, "jitted", boom)

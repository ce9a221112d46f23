"""Shared fixtures: the bundled library, a tiny test library, the --runslow / --runperf
switches (tests marked `slow` or `perf` are skipped by default; `make test-all` runs them) and
the default suite's compiler setting (pytest_configure)."""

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


TEST_XLA_FLAG = "--xla_cpu_use_fusion_emitters=false"  # see pytest_configure


def pytest_configure(config):
    """The default suite compiles with XLA:CPU's legacy loop emitters: about half the suite's
    time is XLA compiling small programs, which these compile much faster, with the same
    float32 arithmetic (the programs run slower, which these tests do not measure). With the
    slow tests or the checks of compiled programs (make test-all), or with
    MODARM_TEST_PRODUCTION_XLA=1, the suite uses the settings users get."""
    production = config.getoption("--runslow") or config.getoption("--runperf")
    production |= os.environ.get("MODARM_TEST_PRODUCTION_XLA", "") not in ("", "0")
    flags = os.environ.get("XLA_FLAGS", "")
    if not production and "xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {TEST_XLA_FLAG}".strip()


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

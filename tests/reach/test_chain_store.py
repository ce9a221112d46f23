"""The chain store: a stored chain equals the compiled one, a later process reads it without
compiling, other module content makes another entry, and a torn entry is compiled again."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from modarm_jax.compiler import compile_chain
from modarm_jax.reach import chain_store

NAMES = ["base_flange", "shoulder", "link_100", "elbow", "gripper"]


@pytest.fixture
def store(tmp_path, monkeypatch):
    monkeypatch.setenv("MODARM_CACHE_DIR", str(tmp_path))
    return tmp_path / "chains"


def _same(a, b):
    jax.tree.map(np.testing.assert_array_equal, a, b)


def _no_compile(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("compiled a stored chain")

    monkeypatch.setattr("modarm_jax.compiler.compile_chain", boom)


def test_stored_chain_equals_the_compiled_one_and_is_read_back(library, store, monkeypatch):
    design = library.design(NAMES)
    want = compile_chain(design, num_slots=8)
    _same(chain_store.stored_chain(design, 8), want)
    assert len(list(store.glob("*.pickle"))) == 1
    _no_compile(monkeypatch)
    _same(chain_store.stored_chain(design, 8), want)


def test_other_content_or_slots_make_other_entries(library, store):
    design = library.design(NAMES)
    chain_store.stored_chain(design, 8)
    chain_store.stored_chain(design, 15)
    heavier = dataclasses.replace(design.modules[2], mass=design.modules[2].mass + 1.0)
    other = dataclasses.replace(design, modules=(*design.modules[:2], heavier, *design.modules[3:]))
    got = chain_store.stored_chain(other, 8)
    assert float(got.mass) == pytest.approx(design.mass + 1.0)
    assert len(list(store.glob("*.pickle"))) == 3


@pytest.mark.bad_input
def test_torn_entry_is_compiled_again(library, store):
    design = library.design(NAMES)
    want = chain_store.stored_chain(design, 8)
    (entry,) = store.glob("*.pickle")
    entry.write_bytes(entry.read_bytes()[:20])
    _same(chain_store.stored_chain(design, 8), want)


def test_store_off_compiles(library, store, monkeypatch):
    monkeypatch.setenv("MODARM_CACHE_DIR", "off")
    design = library.design(NAMES)
    _same(chain_store.stored_chain(design, 8), compile_chain(design, num_slots=8))
    assert not store.exists()

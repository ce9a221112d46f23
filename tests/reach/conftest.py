"""Fixtures of the reach tests."""

from __future__ import annotations

import pytest


@pytest.fixture
def no_jit(monkeypatch):
    """workspace_map fails the test if it compiles anything (inputs must be checked first)."""
    from modarm_jax.reach import sharding, workspace_maps

    def boom(*a, **k):
        raise AssertionError("compiled before the input was checked")

    monkeypatch.setattr(sharding, "chunk_program", boom)
    monkeypatch.setattr(workspace_maps, "compile_chain", boom)

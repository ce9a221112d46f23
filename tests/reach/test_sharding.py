"""Sharding helpers of workspace_map: chunk sizes, device choice, float32 host trees."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from modarm_jax.errors import WorkspaceError
from modarm_jax.reach import sharding


def test_stage_batch_is_a_power_of_two_multiple_of_the_devices_capped_by_the_chunk():
    assert sharding.stage_batch(150, 64, 64, 1) == 64
    assert sharding.stage_batch(10, 64, 4096, 1) == 64
    assert sharding.stage_batch(100, 1, 4096, 3) == 129  # 128 rounded up to 3 devices
    assert sharding.stage_batch(5000, 1, 4098, 3) == 4098


def test_select_devices():
    assert sharding.select_devices(None) == tuple(jax.local_devices())
    assert sharding.select_devices(1) == tuple(jax.local_devices())[:1]
    with pytest.raises(WorkspaceError, match="devices: 99 requested"):
        sharding.select_devices(99)
    with pytest.raises(WorkspaceError, match="empty device list"):
        sharding.select_devices([])


def test_float32_tree_converts_floats_only():
    t = sharding.float32_tree({"a": np.zeros(2), "b": np.arange(3), "c": np.ones(1, bool)})
    assert t["a"].dtype == np.float32 and t["b"].dtype == np.arange(3).dtype
    assert t["c"].dtype == bool

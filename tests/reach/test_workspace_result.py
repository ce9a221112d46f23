"""Slice maps of a workspace map: targets binned by height and x, y, reached share per cell."""

from __future__ import annotations

import numpy as np

from modarm_jax.reach import slice_maps


def test_slice_maps():
    pos = np.array([[0.1, 0.1, 0.1], [0.1, 0.1, 0.2], [-0.9, 0.9, 0.9], [5, 5, 5]])
    maps = slice_maps(pos, np.array([True, False, True, True]), np.array([[-1, -1, 0],
                      [1, 1, 1]]), heights=4, bins=2)  # fmt: skip
    assert maps["total"].shape == (4, 2, 2) and maps["total"].sum() == 3  # (5,5,5) is outside
    assert maps["share"][0, 1, 1] == 0.5 and maps["share"][3, 0, 1] == 1.0
    assert np.isnan(maps["share"][1, 0, 0])

"""Targets and obstacle scenes of a workspace map: random and loaded scenes, sampled targets
(prefix-stable, inside the region)."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from helpers import ROOT
from reach.workspace_cases import CUBE

from modarm_jax.errors import ModarmError
from modarm_jax.reach import load_obstacles, obstacle_boxes, random_obstacles, sample_targets
from modarm_jax.tasks import GRID_SHAPE


def test_obstacle_scenes(tmp_path):
    assert len(random_obstacles(jax.random.PRNGKey(0), 0.0)) == 0
    full = random_obstacles(jax.random.PRNGKey(0), 1.0)
    assert len(full) == np.prod(GRID_SHAPE) - 4  # every cell but the 4 around the base
    grid = np.zeros(GRID_SHAPE, bool)
    grid[6, 6, 1] = True
    f = tmp_path / "grid.json"
    f.write_text(json.dumps(grid.astype(int).tolist()))
    np.testing.assert_allclose(load_obstacles(f), obstacle_boxes(CUBE))
    demo = load_obstacles(ROOT / "experiments/tasks/demo_tasks.json")
    np.testing.assert_allclose(demo, obstacle_boxes(CUBE))
    t = {"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1], "obstacles": CUBE},
                   {"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]}  # fmt: skip
    f.write_text(json.dumps(t))
    with pytest.raises(ModarmError, match="different obstacles"):
        load_obstacles(f)
    f.write_text("{broken")
    with pytest.raises(ModarmError, match="broken JSON"):
        load_obstacles(f)


def test_sample_targets_prefix_stable_and_in_region():
    key = jax.random.PRNGKey(5)
    p, d = sample_targets(key, 1500, [-1, -1, 0], [1, 1, 1])
    p2, d2 = sample_targets(key, 40, [-1, -1, 0], [1, 1, 1])
    np.testing.assert_array_equal(p[:40], p2)
    np.testing.assert_array_equal(d[:40], d2)
    assert p.min() >= -1 and p.max() <= 1 and p[:, 2].min() >= 0
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-5)
    assert abs(d.mean(0)).max() < 0.1  # roughly uniform on the sphere
    _, d3 = sample_targets(key, 40, [-1, -1, 0], [1, 1, 1], direction=(0, 0, -2))
    np.testing.assert_allclose(d3, np.tile([0, 0, -1], (40, 1)))

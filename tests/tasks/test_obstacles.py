"""Obstacle grids: grid_to_boxes and tasks_occupancy."""

from __future__ import annotations

import numpy as np

from modarm_jax.tasks import GRID_SHAPE, grid_to_boxes, make_tasks, tasks_occupancy


def test_grid_to_boxes_counts():
    g = np.zeros(GRID_SHAPE, bool)
    g[0, 0, 0] = g[3, 4, 2] = True
    assert grid_to_boxes(g).shape == (2, 2, 3)


def test_tasks_occupancy_inverts_grid_obstacles():
    rng = np.random.default_rng(0)
    grid = rng.random(GRID_SHAPE) < 0.1
    grid[3:5, 3:5, 0] = False  # the base cells
    grid[6, 6, 3] = False  # the target cell
    t = make_tasks([[0.6, 0.6, 0.9]], [[0, 0, 1]], obstacles=grid)
    np.testing.assert_array_equal(tasks_occupancy(t)[0], grid)

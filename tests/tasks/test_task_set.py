"""make_tasks: shapes and obstacle forms, and a clear TaskError for every bad input."""

from __future__ import annotations

import numpy as np
import pytest

from modarm_jax import TaskError
from modarm_jax.tasks import GRID_SHAPE, make_tasks


def test_make_tasks_shapes_and_obstacle_forms():
    t = make_tasks([[0.3, 0, 0.5], [0, 0.3, 0.5]], [[0, 0, 1], [1, 0, 0]])
    assert t.position.shape == (2, 3) and t.box_mask.shape == (2, 1) and not t.box_mask.any()
    t = make_tasks([[0.3, 0, 0.5]], [[0, 0, 1]], obstacles=[[0.5, 0.5, 0.5], [-0.5, 0.5, 0.5]])
    assert t.box_mask.sum() == 2
    np.testing.assert_allclose(t.boxes(0)[0], [[0.375, 0.375, 0.375], [0.625, 0.625, 0.625]])
    grid = np.zeros(GRID_SHAPE, bool)
    grid[7, 7, 3] = True
    t = make_tasks([[0.3, 0, 0.5]], [[0, 0, 1]], obstacles=grid)
    np.testing.assert_allclose(t.boxes(0), [[[0.75, 0.75, 0.75], [1.0, 1.0, 1.0]]])
    # per-task obstacles
    t = make_tasks([[0.3, 0, 0.5]] * 2, [[0, 0, 1]] * 2, obstacles=[None, [[0.5, 0.5, 0.5]]])
    assert t.box_mask.sum(axis=1).tolist() == [0, 1]


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        (
            dict(positions=[[0.1, 0, 0.5]], directions=[[0, 0, 0]]),
            r"directions\[0\]: zero direction",
        ),
        (dict(positions=[[0.1, 0, 0.5]], directions=[[0, 0, 2]]), r"directions\[0\]: not a unit"),
        (dict(positions=[[np.nan, 0, 0.5]], directions=[[0, 0, 1]]), r"positions: NaN"),
        (
            dict(positions=[[0.1, 0, 1.5]], directions=[[0, 0, 1]]),
            r"positions\[0\].*outside the task space",
        ),
        (dict(positions=np.zeros((0, 3)), directions=np.zeros((0, 3))), r"empty"),
        (
            dict(positions=[[0.5, 0, 0.5]], directions=[[0, 0, 1]], obstacles=[[0.0, 0.0, 0.1]]),
            r"obstacles\[0\].*overlaps the base",
        ),
        (dict(positions=[[0.5, 0, 0.5]], directions=[[0, 0, 1]], eps_p=0.0), r"eps_p\[0\]"),
    ],
)
@pytest.mark.bad_input
def test_make_tasks_errors(kwargs, pattern):
    with pytest.raises(TaskError, match=pattern):
        make_tasks(**kwargs)


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        ({"obstacles": [[0.5, 0.5, 0.5]], "edge": -0.25}, r"edge must be a positive number \[m\], got -0.25"),
        ({"obstacles": [[0.5, 0.5, 0.5]], "edge": True}, r"edge must be a positive number"),
        ({"positions": [[True, 0.0, 0.5]]}, r"positions: expected numbers, got a boolean"),
        ({"eps_p": "tight"}, r"eps_p: expected numbers"),
        ({"obstacles": [[0.5, 0.5], [0.5]]}, r"obstacles: expected numbers \(a regular array\)"),
    ],
)  # fmt: skip
@pytest.mark.bad_input
def test_make_tasks_refuses_malformed_numbers(kwargs, pattern):
    args = {"positions": [[0.3, 0.0, 0.5]], "directions": [[0.0, 0.0, 1.0]], **kwargs}
    with pytest.raises(TaskError, match=pattern):
        make_tasks(**args)

"""Tasks: construction, file loading, sampling, and a clear TaskError for every bad input."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from modarm_jax import ModarmError, TaskError
from modarm_jax.tasks import (
    BASE_KEEPOUT,
    GRID_SHAPE,
    grid_to_boxes,
    load_tasks,
    make_tasks,
    sample_tasks,
    tasks_to_json,
)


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
def test_make_tasks_errors(kwargs, pattern):
    with pytest.raises(TaskError, match=pattern):
        make_tasks(**kwargs)


def _write(tmp_path, data):
    p = tmp_path / "tasks.json"
    p.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return p


def test_load_tasks_roundtrip(tmp_path):
    data = {
        "eps_p": 0.05,
        "obstacles": {"cubes": [[0.5, 0.5, 0.5]]},
        "tasks": [
            {"position": [0.3, 0.1, 0.4], "direction": [0, 0, -1]},
            {"position": [0.2, -0.3, 0.6], "direction": [1, 0, 0], "eps_n": 0.02,
             "obstacles": [[-0.5, -0.5, 0.5]]},
        ],
    }  # fmt: skip
    t = load_tasks(_write(tmp_path, data))
    assert len(t) == 2
    np.testing.assert_allclose(t.eps_p, [0.05, 0.05])
    np.testing.assert_allclose(t.eps_n, [0.1, 0.02])
    assert t.box_mask.sum(axis=1).tolist() == [1, 2]
    t2 = load_tasks(_write(tmp_path, tasks_to_json(t)))
    np.testing.assert_allclose(t2.position, t.position)
    np.testing.assert_allclose(t2.boxes(1), t.boxes(1))


@pytest.mark.parametrize(
    "data, pattern",
    [
        ("{not json", r"broken JSON"),
        ({"tasks": []}, r"tasks: the task list is empty"),
        ({"tasks": [{"position": [0.1, 0, 0.5]}]}, r"tasks\[0\]\.direction: missing"),
        ({"tasks": [{"position": [0.1, 0, 0.5], "direction": [0, 0, 0]}]}, r"tasks\[0\]\.direction: zero"),
        ({"tasks": [{"position": [0.1, 0, 0.5], "direction": [0, 1, 1]}]}, r"tasks\[0\]\.direction: not a unit"),
        ({"tasks": [{"position": [0.1, "x", 0.5], "direction": [0, 0, 1]}]}, r"tasks\[0\]\.position: expected numbers"),
        ({"tasks": [{"position": [0.1, 0, 0.5, 1], "direction": [0, 0, 1]}]}, r"tasks\[0\]\.position: expected 3"),
        ({"tasks": [{"position": [3, 0, 0.5], "direction": [0, 0, 1]}]}, r"tasks\[0\]\.position.*outside"),
        ({"obstacles": [[0, 0, 0]], "tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]},
         r"tasks\[0\]\.obstacles.*overlaps the base"),
        ({"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1], "eps_p": -1}]}, r"tasks\[0\]\.eps_p"),
        ({"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1], "speed": 1}]}, r"unknown keys \['speed'\]"),
    ],
)  # fmt: skip
def test_load_tasks_errors_name_file_and_field(tmp_path, data, pattern):
    p = _write(tmp_path, data)
    with pytest.raises(TaskError, match=pattern) as info:
        load_tasks(p)
    assert str(p) in str(info.value) and isinstance(info.value, ModarmError)


def test_sample_tasks_respects_bounds_base_and_target_cells():
    t = sample_tasks(jax.random.PRNGKey(0), 200, p_o=0.3)
    pos = np.asarray(t.position)
    assert np.all(pos[:, :2] >= -0.5) and np.all(pos[:, :2] <= 0.5)
    assert np.all(pos[:, 2] >= 0) and np.all(pos[:, 2] <= 1)
    np.testing.assert_allclose(np.linalg.norm(t.direction, axis=1), 1, atol=1e-6)
    assert t.box_mask.sum() > 200  # p_o = 0.3 fills many cells
    for k in range(len(t)):
        b = t.boxes(k)
        inside = np.all((pos[k] >= b[:, 0]) & (pos[k] <= b[:, 1]), axis=1)
        assert not inside.any()
        lo, hi = BASE_KEEPOUT
        assert not np.any(np.all(b[:, 0] < hi, axis=1) & np.all(b[:, 1] > lo, axis=1))
    # same key, same tasks
    t2 = sample_tasks(jax.random.PRNGKey(0), 200, p_o=0.3)
    np.testing.assert_array_equal(t2.box_mask, t.box_mask)
    np.testing.assert_array_equal(t2.position, t.position)


def test_grid_to_boxes_counts():
    g = np.zeros(GRID_SHAPE, bool)
    g[0, 0, 0] = g[3, 4, 2] = True
    assert grid_to_boxes(g).shape == (2, 2, 3)


def test_tasks_occupancy_inverts_grid_obstacles():
    from modarm_jax.tasks import tasks_occupancy

    rng = np.random.default_rng(0)
    grid = rng.random(GRID_SHAPE) < 0.1
    grid[3:5, 3:5, 0] = False  # the base cells
    grid[6, 6, 3] = False  # the target cell
    t = make_tasks([[0.6, 0.6, 0.9]], [[0, 0, 1]], obstacles=grid)
    np.testing.assert_array_equal(tasks_occupancy(t)[0], grid)

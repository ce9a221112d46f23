"""Task files: load_tasks round trip through tasks_to_json, and errors naming file and field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from modarm_jax import ModarmError, TaskError
from modarm_jax.tasks import load_tasks, tasks_to_json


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
        ({"obstacles": {"cubes": [["a", 0, 0]]}, "tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]}, r"obstacles\.cubes: expected numbers"),
        ({"edge": "big", "obstacles": [[0.5, 0.5, 0.5]], "tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]}, r"obstacles: edge must be a positive number \[m\], got 'big'"),
        ({"obstacles": {"grid": [[0, 1], [0]]}, "tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]}, r"obstacles\.grid: expected an occupancy grid of shape \(8, 8, 4\)"),
        ({"obstacles": {"grid": [[0.3, 0.2, 0.5]]}, "tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]}, r"obstacles\.grid: expected an occupancy grid"),
        ({"obstacles": [[0.5, 0.5], [0.5]], "tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]}, r"obstacles: expected numbers \(a regular array\)"),
        ({"tasks": [{"position": [True, 0, 0.5], "direction": [0, 0, 1]}]}, r"tasks\[0\]\.position: expected numbers, got a boolean"),
        ({"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1], "eps_p": True}]}, r"tasks\[0\]\.eps_p: tolerance must be a number > 0, got True"),
        ({"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1], "payload": -1}]}, r"tasks\[0\]\.payload.*0\.\.100 kg, got -1"),
        ({"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1], "payload": 1e6}]}, r"tasks\[0\]\.payload.*got 1000000"),
        ({"payload": "heavy", "tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]}, r"tasks\[0\]\.payload: expected a mass in kg, got 'heavy'"),
        ({"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1], "payload": True}]}, r"tasks\[0\]\.payload: expected a mass"),
        ('{"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1], "payload": NaN}]}', r"tasks\[0\]\.payload: expected a mass in kg, got nan"),
    ],
)  # fmt: skip
@pytest.mark.bad_input
def test_load_tasks_errors_name_file_and_field(tmp_path, data, pattern):
    p = _write(tmp_path, data)
    with pytest.raises(TaskError, match=pattern) as info:
        load_tasks(p)
    assert str(p) in str(info.value) and isinstance(info.value, ModarmError)


def test_payload_per_task_and_file_wide(tmp_path):
    """A file-wide payload applies to every task that gives none; the round trip keeps it."""
    data = {
        "payload": 0.5,
        "tasks": [
            {"position": [0.3, 0.1, 0.4], "direction": [0, 0, -1]},
            {"position": [0.2, -0.3, 0.6], "direction": [1, 0, 0], "payload": 2.0},
        ],
    }
    t = load_tasks(_write(tmp_path, data))
    np.testing.assert_allclose(t.payload, [0.5, 2.0])
    np.testing.assert_allclose(load_tasks(_write(tmp_path, tasks_to_json(t))).payload, [0.5, 2.0])
    plain = load_tasks(_write(tmp_path, {"tasks": data["tasks"][:1]}))
    np.testing.assert_allclose(plain.payload, [0.0])

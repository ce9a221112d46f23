"""Task files: reading (load_tasks, every error naming the file and field) and writing
(tasks_to_json) the JSON task format."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from modarm_jax.errors import TaskError
from modarm_jax.host import as_path, read_json
from modarm_jax.tasks.obstacles import (
    CELL,
    TASK_SPACE_HI,
    TASK_SPACE_LO,
    _as_float,
    _boxes_of,
    _check_boxes,
)
from modarm_jax.tasks.task_set import MAX_PAYLOAD, Tasks, make_tasks

__all__ = ["load_tasks", "tasks_to_json"]


def load_tasks(path: str | Path) -> Tasks:
    """Read a task file (JSON; format in the README). Errors name the file and field."""
    path = as_path("tasks", path, TaskError)
    data = read_json(path, TaskError)
    try:
        return _tasks_from_json(data)
    except TaskError as e:
        raise TaskError(f"{path}: {e}") from None


def _tasks_from_json(data) -> Tasks:
    items = _task_items(data)
    fields = [_task_fields(data, i, it) for i, it in enumerate(items)]
    pos, dirs, eps_p, eps_n, obs, pay = (list(x) for x in zip(*fields, strict=True))
    d = np.asarray(_as_float(dirs, "direction"))
    for i, v in enumerate(d):
        n = np.linalg.norm(v)
        if n < 1e-9:
            raise TaskError(f"tasks[{i}].direction: zero direction {v.tolist()}")
        if abs(n - 1) > 1e-3:
            raise TaskError(f"tasks[{i}].direction: not a unit vector {v.tolist()} (norm {n:.6g})")
    p = np.asarray(pos, dtype=np.float64)
    for i, v in enumerate(p):
        if np.any(v < TASK_SPACE_LO) or np.any(v > TASK_SPACE_HI):
            raise TaskError(
                f"tasks[{i}].position: target {v.tolist()} is outside the task space "
                f"{TASK_SPACE_LO.tolist()}..{TASK_SPACE_HI.tolist()} m"
            )
    for i, o in enumerate(obs):
        if o is not None:
            try:
                _check_boxes(np.asarray(o["boxes"]), "obstacles")
            except TaskError as e:
                raise TaskError(f"tasks[{i}].{e}") from None
        for name, val in (("eps_p", eps_p[i]), ("eps_n", eps_n[i])):
            bad = isinstance(val, bool) or not isinstance(val, int | float)
            if bad or not np.isfinite(val) or val <= 0:
                raise TaskError(f"tasks[{i}].{name}: tolerance must be a number > 0, got {val!r}")
        val = pay[i]
        if isinstance(val, bool) or not isinstance(val, int | float) or not np.isfinite(val):
            raise TaskError(f"tasks[{i}].payload: expected a mass in kg, got {val!r}")
        if not 0 <= val <= MAX_PAYLOAD:
            raise TaskError(
                f"tasks[{i}].payload: a payload must be 0..{MAX_PAYLOAD:g} kg, got {val}"
            )
    return make_tasks(p, d, obstacles=obs, eps_p=eps_p, eps_n=eps_n, payload=pay)


def _task_items(data) -> list:
    """The "tasks" list of a task file's top-level object (its keys checked)."""
    if not isinstance(data, dict):
        raise TaskError(
            f"top level must be an object with a 'tasks' list, got {type(data).__name__}"
        )
    top = {"tasks", "eps_p", "eps_n", "payload", "obstacles", "edge", "description", "name"}
    unknown = set(data) - top
    if unknown:
        raise TaskError(f"unknown top-level keys {sorted(unknown)}")
    items = data.get("tasks")
    if not isinstance(items, list):
        raise TaskError("tasks: must be a list of {position, direction} objects")
    if not items:
        raise TaskError("tasks: the task list is empty")
    return items


def _task_fields(data: dict, i: int, it) -> tuple:
    """(position, direction, eps_p, eps_n, obstacles, payload) of task i, the file-wide defaults and
    obstacles merged in (obstacles as {"boxes": [...]} or None)."""
    if not isinstance(it, dict):
        raise TaskError(f"tasks[{i}]: must be an object, got {it!r}")
    for key in ("position", "direction"):
        if key not in it:
            raise TaskError(f"tasks[{i}].{key}: missing")
        v = it[key]
        arr = _as_float(v, f"tasks[{i}].{key}")
        if arr.shape != (3,):
            raise TaskError(f"tasks[{i}].{key}: expected 3 numbers, got {v!r}")
    unknown = set(it) - {"position", "direction", "eps_p", "eps_n", "payload", "obstacles", "name"}
    if unknown:
        raise TaskError(f"tasks[{i}]: unknown keys {sorted(unknown)}")
    eps_p = it.get("eps_p", data.get("eps_p", 0.1))
    eps_n = it.get("eps_n", data.get("eps_n", 0.1))
    shared = _boxes_of(data.get("obstacles"), "obstacles", data.get("edge", CELL))
    own = _boxes_of(it.get("obstacles"), f"tasks[{i}].obstacles", data.get("edge", CELL))
    obs = {"boxes": np.concatenate([shared, own]).tolist()} if len(shared) + len(own) else None
    payload = it.get("payload", data.get("payload", 0.0))
    return it["position"], it["direction"], eps_p, eps_n, obs, payload


def tasks_to_json(tasks: Tasks) -> dict:
    """Inverse of load_tasks (obstacles written as explicit boxes)."""
    out = []
    for t in range(len(tasks)):
        item = {
            "position": np.asarray(tasks.position[t]).tolist(),
            "direction": np.asarray(tasks.direction[t]).tolist(),
            "eps_p": float(tasks.eps_p[t]),
            "eps_n": float(tasks.eps_n[t]),
        }
        if float(tasks.payload[t]):
            item["payload"] = float(tasks.payload[t])
        b = tasks.boxes(t)
        if len(b):
            item["obstacles"] = {"boxes": b.tolist()}
        out.append(item)
    return {"tasks": out}

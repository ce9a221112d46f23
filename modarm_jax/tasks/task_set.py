"""Tasks: target poses (position [m] + unit tool direction) with tolerances and obstacle boxes,
built and validated by make_tasks."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np

from modarm_jax import struct
from modarm_jax.errors import ModarmError, TaskError
from modarm_jax.host import check_numbers
from modarm_jax.tasks.obstacles import (
    CELL,
    GRID_SHAPE,
    TASK_SPACE_HI,
    TASK_SPACE_LO,
    _as_float,
    _boxes_of,
    _check_boxes,
)

__all__ = [
    "Tasks",
    "make_tasks",
    "MAX_PAYLOAD",
    "check_payloads",
    "TASK_BUCKETS",
    "task_bucket",
    "pad_tasks",
]

# padded task counts of the device programs: one compile per bucket, multiples of the last above
TASK_BUCKETS = (8, 16, 32, 64)


@struct.dataclass
class Tasks:
    """T tasks. position, direction [T, 3]; eps_p [T] [m]; eps_n [T] (1 - n.n_ee);
    obstacle boxes per task: box_lo, box_hi [T, K, 3] [m] with box_mask [T, K]; payload [T]
    [kg] held at the tool point (the static joint torque check)."""

    position: jax.Array
    direction: jax.Array
    eps_p: jax.Array
    eps_n: jax.Array
    box_lo: jax.Array
    box_hi: jax.Array
    box_mask: jax.Array
    payload: jax.Array

    def __len__(self) -> int:
        return int(self.position.shape[0])

    @property
    def num_boxes(self) -> int:
        return int(self.box_mask.shape[1])

    def boxes(self, t: int) -> np.ndarray:
        """Active obstacle boxes of task t as a [K', 2, 3] array (lo, hi) [m]."""
        m = np.asarray(self.box_mask[t])
        return np.stack([np.asarray(self.box_lo[t])[m], np.asarray(self.box_hi[t])[m]], axis=1)


def make_tasks(
    positions,
    directions,
    obstacles=None,
    eps_p: float | Sequence[float] = 0.1,
    eps_n: float | Sequence[float] = 0.1,
    edge: float = CELL,
    check_space: bool = True,
    payload: float | Sequence[float] = 0.0,
) -> Tasks:
    """Build validated Tasks from arrays of shape [T, 3] (positions [m], unit directions).

    obstacles: None; cube centres [K, 3] (edge `edge` [m]) or an occupancy grid [8, 8, 4]
    shared by all tasks; or a list of T such specs (one per task). Raises TaskError naming the
    field and value for NaNs, zero or non-unit directions, targets outside the task space,
    obstacles overlapping the base, bad tolerances, payloads outside 0..MAX_PAYLOAD [kg] and
    empty task lists."""
    pos, dirs = _targets(positions, directions, check_space)
    T = pos.shape[0]
    eps_p_arr, eps_n_arr = (
        _per_task(v, T, name) for name, v in (("eps_p", eps_p), ("eps_n", eps_n))
    )
    for name, arr in (("eps_p", eps_p_arr), ("eps_n", eps_n_arr)):
        bad = np.flatnonzero(arr <= 0)
        if len(bad):
            raise TaskError(f"{name}[{bad[0]}]: tolerance must be > 0, got {arr[bad[0]]}")
    box_lo, box_hi, box_mask = _box_arrays(_task_boxes(obstacles, T, edge))
    payload_arr = check_payloads(payload, T)
    return Tasks(
        position=pos,
        direction=dirs,
        eps_p=eps_p_arr,
        eps_n=eps_n_arr,
        box_lo=box_lo,
        box_hi=box_hi,
        box_mask=box_mask,
        payload=payload_arr,
    )


MAX_PAYLOAD = 100.0  # [kg]: larger payloads are refused as input errors


def _per_task(value, T: int, field: str, error: type[ModarmError] = TaskError) -> np.ndarray:
    """value [T]: one finite number for every task or one per task (`error` naming `field`)."""
    arr = check_numbers(field, value, error=error)
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != T):
        raise error(f"{field}: expected one number or {T} (one per task), got shape {arr.shape}")
    return np.broadcast_to(arr, (T,)).copy()


def check_payloads(
    payload, T: int, field: str = "payload", error: type[ModarmError] = TaskError
) -> np.ndarray:
    """Payloads [T] [kg]: one number for every task or one per task, each in 0..MAX_PAYLOAD
    (`error` naming `field`, the task when there are several, and the value)."""
    arr = _per_task(payload, T, field, error)
    bad = np.flatnonzero(~((arr >= 0) & (arr <= MAX_PAYLOAD)))
    if len(bad):
        where = f"[{bad[0]}]" if np.ndim(payload) else ""
        raise error(f"{field}{where}: a payload must be 0..{MAX_PAYLOAD:g} kg, got {arr[bad[0]]}")
    return arr


def _targets(positions, directions, check_space: bool) -> tuple[np.ndarray, np.ndarray]:
    """Checked target positions [T, 3] and their directions normalised to unit length."""
    pos = _as_float(positions, "positions")
    dirs = _as_float(directions, "directions")
    if pos.ndim == 1 and pos.size == 3:
        pos = pos[None]
    if dirs.ndim == 1 and dirs.size == 3:
        dirs = dirs[None]
    if pos.size == 0:
        raise TaskError("positions: the task list is empty")
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise TaskError(f"positions: expected shape [T, 3], got {pos.shape}")
    if dirs.shape != pos.shape:
        raise TaskError(f"directions: expected shape {pos.shape} like positions, got {dirs.shape}")
    norms = np.linalg.norm(dirs, axis=1)
    for t in range(pos.shape[0]):
        if norms[t] < 1e-9:
            raise TaskError(f"directions[{t}]: zero direction {dirs[t].tolist()}")
        if abs(norms[t] - 1) > 1e-3:
            raise TaskError(
                f"directions[{t}]: not a unit vector {dirs[t].tolist()} (norm {norms[t]:.6g})"
            )
        if check_space and (np.any(pos[t] < TASK_SPACE_LO) or np.any(pos[t] > TASK_SPACE_HI)):
            raise TaskError(
                f"positions[{t}]: target {pos[t].tolist()} is outside the task space "
                f"{TASK_SPACE_LO.tolist()}..{TASK_SPACE_HI.tolist()} m"
            )
    return pos, dirs / norms[:, None]


def _task_boxes(obstacles, T: int, edge: float) -> list[np.ndarray]:
    """The [K_t, 2, 3] obstacle boxes of each of the T tasks (one spec shared by all tasks or
    one per task), none overlapping the base."""
    per_task = (
        isinstance(obstacles, list | tuple)
        and len(obstacles) == T
        and T > 0
        and (
            obstacles[0] is None
            or isinstance(obstacles[0], dict)
            or np.ndim(obstacles[0]) in (2, 3)
        )
    )
    if isinstance(obstacles, np.ndarray) and obstacles.shape == (T, *GRID_SHAPE):
        per_task = True
    if per_task:
        boxes = [_boxes_of(o, f"obstacles[{t}]", edge) for t, o in enumerate(obstacles)]  # type: ignore[arg-type]
    else:
        shared = _boxes_of(obstacles, "obstacles", edge)
        boxes = [shared] * T
    for t, b in enumerate(boxes):
        _check_boxes(b, f"obstacles[{t}]" if per_task else "obstacles")
    return boxes


def _box_arrays(boxes: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """box_lo, box_hi [T, K, 3] and box_mask [T, K] with K the most boxes of a task (>= 1)."""
    T = len(boxes)
    K = max(1, max(len(b) for b in boxes))
    box_lo = np.zeros((T, K, 3))
    box_hi = np.zeros((T, K, 3))
    box_mask = np.zeros((T, K), dtype=bool)
    for t, b in enumerate(boxes):
        box_lo[t, : len(b)], box_hi[t, : len(b)], box_mask[t, : len(b)] = b[:, 0], b[:, 1], True
    return box_lo, box_hi, box_mask


def task_bucket(n: int) -> int:
    """The padded number of tasks for n tasks: the next of TASK_BUCKETS, above them the next
    multiple of the last."""
    last = TASK_BUCKETS[-1]
    return next((b for b in TASK_BUCKETS if b >= n), -(-n // last) * last)


def pad_tasks(tasks: Tasks, n: int | None = None) -> Tasks:
    """Tasks padded on the task axis to n tasks (None: task_bucket) with copies of task 0, so that
    problems with a few more or fewer tasks share compilations; results of the copies are
    dropped by the caller (the first len(tasks) rows are the tasks themselves)."""
    T = len(tasks)
    n = task_bucket(T) if n is None else n
    if n < T:
        raise TaskError(f"pad_tasks: n={n} is smaller than the {T} tasks")
    if n == T:
        return tasks
    idx = np.concatenate([np.arange(T), np.zeros(n - T, np.int64)])
    return jax.tree.map(lambda x: np.asarray(x)[idx], tasks)

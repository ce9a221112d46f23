"""Obstacles: the task space and its occupancy grid, obstacle specs parsed into boxes, the base
keep-out, box padding for shared compilations and the point-in-box test.

The paper's task space is the box [-1, 1] x [-1, 1] x [0, 1] m, cut into 0.25 m cells (an
8 x 8 x 4 occupancy grid); the base stands at the origin and no obstacle may overlap it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from modarm_jax.errors import TaskError
from modarm_jax.host import check_numbers

if TYPE_CHECKING:
    from modarm_jax.tasks.task_set import Tasks

__all__ = [
    "TASK_SPACE_LO",
    "TASK_SPACE_HI",
    "CELL",
    "GRID_SHAPE",
    "BASE_KEEPOUT",
    "BOX_BUCKETS",
    "box_bucket",
    "pad_box_arrays",
    "pad_boxes",
    "inside_boxes",
    "grid_to_boxes",
    "tasks_occupancy",
]

TASK_SPACE_LO = np.array([-1.0, -1.0, 0.0])  # [m]
TASK_SPACE_HI = np.array([1.0, 1.0, 1.0])  # [m]
CELL = 0.25  # obstacle cube edge [m]
GRID_SHAPE = (8, 8, 4)
BASE_KEEPOUT = np.array([[-0.05, -0.05, 0.0], [0.05, 0.05, 0.05]])  # [m] around the base


def grid_to_boxes(grid: np.ndarray) -> np.ndarray:
    """Occupancy grid [8, 8, 4] (bool) -> [K, 2, 3] boxes (lo, hi) of the occupied cells."""
    idx = np.argwhere(np.asarray(grid, dtype=bool))
    lo = TASK_SPACE_LO + idx * CELL
    return np.stack([lo, lo + CELL], axis=1) if len(idx) else np.zeros((0, 2, 3))


def tasks_occupancy(tasks: Tasks) -> np.ndarray:
    """Occupancy grids [T, 8, 8, 4] bool of the tasks' obstacle boxes: the cells each active box
    overlaps (with positive volume)."""
    idx = np.stack(np.meshgrid(*(np.arange(n) for n in GRID_SHAPE), indexing="ij"), -1)
    c_lo = TASK_SPACE_LO + idx * CELL  # [8,8,4,3]
    c_hi = c_lo + CELL
    lo, hi, m = (np.asarray(x) for x in (tasks.box_lo, tasks.box_hi, tasks.box_mask))
    tol = 1e-9
    over = np.all(
        (lo[:, :, None, None, None] < c_hi - tol) & (hi[:, :, None, None, None] > c_lo + tol), -1
    )  # [T,K,8,8,4]
    return np.any(over & m[:, :, None, None, None], axis=1)


def _grid_like(spec) -> bool:
    """A nested list of the occupancy grid's shape (8 x 8 x 4)."""
    try:
        return np.asarray(spec, dtype=object).shape == GRID_SHAPE
    except ValueError:
        return False


def _grid_boxes(spec, field: str) -> np.ndarray:
    """The occupied cells of an occupancy grid [8, 8, 4] of 0/1 (or booleans) as boxes."""
    try:
        arr = np.asarray(spec)
    except ValueError:
        arr = np.asarray(spec, dtype=object)
    if arr.shape != GRID_SHAPE or arr.dtype == object:
        raise TaskError(f"{field}: expected an occupancy grid of shape {GRID_SHAPE} of 0/1 values")
    if arr.dtype != bool and not np.all(np.isin(arr, (0, 1))):
        raise TaskError(f"{field}: occupancy grid must hold 0/1 values")
    return grid_to_boxes(arr.astype(bool))


def _cubes_to_boxes(centres: np.ndarray, edge: float) -> np.ndarray:
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    return np.stack([c - edge / 2, c + edge / 2], axis=1)


def _boxes_of(spec, field: str, edge: float = CELL) -> np.ndarray:
    """Obstacles of one task: None, cube centres [K, 3], an occupancy grid [8, 8, 4], or a dict
    {"cubes": [[x, y, z], ...], "edge": e} / {"grid": [...]} / {"boxes": [[lo, hi], ...]}."""
    if (
        isinstance(edge, bool)
        or not isinstance(edge, int | float)
        or not np.isfinite(edge)
        or edge <= 0
    ):
        raise TaskError(f"{field}: edge must be a positive number [m], got {edge!r}")
    if spec is None:
        return np.zeros((0, 2, 3))
    if isinstance(spec, dict):
        unknown = set(spec) - {"cubes", "edge", "grid", "boxes"}
        if unknown:
            raise TaskError(f"{field}: unknown keys {sorted(unknown)} (use cubes/edge/grid/boxes)")
        out = []
        e = spec.get("edge", edge)
        if isinstance(e, bool) or not isinstance(e, int | float) or not np.isfinite(e) or e <= 0:
            raise TaskError(f"{field}.edge: must be a positive number, got {e!r}")
        if "cubes" in spec:
            out.append(_boxes_of(_as_float(spec["cubes"], f"{field}.cubes"), f"{field}.cubes", e))
        if "grid" in spec:
            out.append(_grid_boxes(spec["grid"], f"{field}.grid"))
        if "boxes" in spec:
            b = _as_float(spec["boxes"], f"{field}.boxes")
            if b.ndim != 3 or b.shape[1:] != (2, 3):
                raise TaskError(
                    f"{field}.boxes: must be a list of [lo, hi] pairs, got shape {b.shape}"
                )
            if np.any(b[:, 0] >= b[:, 1]):
                raise TaskError(f"{field}.boxes: every box needs lo < hi, got {b.tolist()}")
            out.append(b)
        return np.concatenate(out) if out else np.zeros((0, 2, 3))
    if _grid_like(spec):
        return _grid_boxes(spec, field)
    arr = _as_float(spec, field)
    if arr.size == 0:
        return np.zeros((0, 2, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise TaskError(
            f"{field}: expected cube centres [K, 3] or an occupancy grid {GRID_SHAPE}, "
            f"got shape {arr.shape}"
        )
    return _cubes_to_boxes(arr, edge)


def _as_float(value, field: str) -> np.ndarray:
    """value as a float64 array: numbers only (no booleans, strings or ragged lists), finite
    (host.check_numbers, a TaskError naming the field)."""
    return check_numbers(field, value, error=TaskError)


def _check_boxes(boxes: np.ndarray, field: str) -> None:
    lo, hi = BASE_KEEPOUT
    for k, (blo, bhi) in enumerate(boxes):
        if np.all(blo < hi) and np.all(bhi > lo):
            raise TaskError(
                f"{field}[{k}]: obstacle box lo={blo.round(4).tolist()} hi={bhi.round(4).tolist()}"
                " overlaps the base at the origin"
            )


# padded obstacle box counts, one compile each: up to 8 boxes (a few cubes), up to 64, the full
# 8 x 8 x 4 grid; the collision check of 64 padded boxes costs little next to the DLS iterations
BOX_BUCKETS = (8, 64, 256)


def box_bucket(k: int) -> int:
    """The padded number of boxes for k boxes: the next of BOX_BUCKETS (k itself above them)."""
    return next((b for b in BOX_BUCKETS if b >= k), k)


def pad_box_arrays(lo, hi, mask, k: int):
    """lo/hi [..., K, 3] and mask [..., K] padded on the box axis to k boxes (mask False)."""
    pad = k - np.shape(mask)[-1]
    if pad == 0:
        return lo, hi, mask
    widths = [(0, 0)] * (np.ndim(mask) - 1) + [(0, pad)]
    return (
        np.pad(np.asarray(lo), [*widths, (0, 0)]),
        np.pad(np.asarray(hi), [*widths, (0, 0)]),
        np.pad(np.asarray(mask), widths, constant_values=False),
    )


def pad_boxes(tasks: Tasks, k: int | None = None) -> Tasks:
    """Tasks with the obstacle axis padded (mask False) to k boxes (None: box_bucket), so that
    problems with a few more or fewer boxes share compilations."""
    K = tasks.num_boxes
    k = box_bucket(K) if k is None else k
    if k < K:
        raise TaskError(f"pad_boxes: k={k} is smaller than the {K} boxes of the tasks")
    if k == K:
        return tasks
    lo, hi, mask = pad_box_arrays(tasks.box_lo, tasks.box_hi, tasks.box_mask, k)
    return tasks.replace(box_lo=lo, box_hi=hi, box_mask=mask)


def inside_boxes(p, lo, hi, mask):
    """Whether points p [..., 3] [m] lie inside an active box: lo/hi [..., K, 3], mask [..., K]
    (broadcast against p's leading axes). numpy or JAX arrays (jittable)."""
    p = p[..., None, :]
    return (((p >= lo) & (p <= hi)).all(axis=-1) & mask).any(axis=-1)

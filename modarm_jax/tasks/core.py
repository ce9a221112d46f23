"""Tasks: target poses (position [m] + unit tool direction) with tolerances and box obstacles.

The paper's task space is the box [-1, 1] x [-1, 1] x [0, 1] m, cut into 0.25 m cells (an
8 x 8 x 4 occupancy grid); targets are sampled in x, y in [-0.5, 0.5], z in [0, 1]; the base
stands at the origin and no obstacle may overlap it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from modarm_jax.errors import TaskError
from modarm_jax.host import read_json

__all__ = [
    "BOX_BUCKETS",
    "box_bucket",
    "pad_box_arrays",
    "pad_boxes",
    "inside_boxes",
    "Tasks",
    "make_tasks",
    "load_tasks",
    "sample_tasks",
    "grid_to_boxes",
    "tasks_occupancy",
    "tasks_to_json",
    "TASK_SPACE_LO",
    "TASK_SPACE_HI",
    "CELL",
    "GRID_SHAPE",
    "TARGET_LO",
    "TARGET_HI",
    "BASE_KEEPOUT",
]

TASK_SPACE_LO = np.array([-1.0, -1.0, 0.0])  # [m]
TASK_SPACE_HI = np.array([1.0, 1.0, 1.0])  # [m]
CELL = 0.25  # obstacle cube edge [m]
GRID_SHAPE = (8, 8, 4)
TARGET_LO = np.array([-0.5, -0.5, 0.0])  # [m] default sampling region of targets
TARGET_HI = np.array([0.5, 0.5, 1.0])
BASE_KEEPOUT = np.array([[-0.05, -0.05, 0.0], [0.05, 0.05, 0.05]])  # [m] around the base


@struct.dataclass
class Tasks:
    """T tasks. position, direction [T, 3]; eps_p [T] [m]; eps_n [T] (1 - n.n_ee);
    obstacle boxes per task: box_lo, box_hi [T, K, 3] [m] with box_mask [T, K]."""

    position: jax.Array
    direction: jax.Array
    eps_p: jax.Array
    eps_n: jax.Array
    box_lo: jax.Array
    box_hi: jax.Array
    box_mask: jax.Array

    def __len__(self) -> int:
        return int(self.position.shape[0])

    @property
    def num_boxes(self) -> int:
        return int(self.box_mask.shape[1])

    def boxes(self, t: int) -> np.ndarray:
        """Active obstacle boxes of task t as a [K', 2, 3] array (lo, hi) [m]."""
        m = np.asarray(self.box_mask[t])
        return np.stack([np.asarray(self.box_lo[t])[m], np.asarray(self.box_hi[t])[m]], axis=1)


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


def _cubes_to_boxes(centres: np.ndarray, edge: float) -> np.ndarray:
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    return np.stack([c - edge / 2, c + edge / 2], axis=1)


def _boxes_of(spec, field: str, edge: float = CELL) -> np.ndarray:
    """Obstacles of one task: None, cube centres [K, 3], an occupancy grid [8, 8, 4], or a dict
    {"cubes": [[x, y, z], ...], "edge": e} / {"grid": [...]} / {"boxes": [[lo, hi], ...]}."""
    if spec is None:
        return np.zeros((0, 2, 3))
    if isinstance(spec, dict):
        unknown = set(spec) - {"cubes", "edge", "grid", "boxes"}
        if unknown:
            raise TaskError(f"{field}: unknown keys {sorted(unknown)} (use cubes/edge/grid/boxes)")
        out = []
        e = spec.get("edge", edge)
        if not isinstance(e, int | float) or not np.isfinite(e) or e <= 0:
            raise TaskError(f"{field}.edge: must be a positive number, got {e!r}")
        if "cubes" in spec:
            out.append(_boxes_of(np.asarray(spec["cubes"], dtype=np.float64), f"{field}.cubes", e))
        if "grid" in spec:
            out.append(_boxes_of(np.asarray(spec["grid"]), f"{field}.grid"))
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
    arr = np.asarray(spec)
    if arr.shape == GRID_SHAPE:
        if arr.dtype != bool and not np.all(np.isin(arr, (0, 1))):
            raise TaskError(f"{field}: occupancy grid must hold 0/1 values")
        return grid_to_boxes(arr.astype(bool))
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
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TaskError(f"{field}: expected numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise TaskError(f"{field}: NaN or infinite value in {arr.tolist()}")
    return arr


def _check_boxes(boxes: np.ndarray, field: str) -> None:
    lo, hi = BASE_KEEPOUT
    for k, (blo, bhi) in enumerate(boxes):
        if np.all(blo < hi) and np.all(bhi > lo):
            raise TaskError(
                f"{field}[{k}]: obstacle box lo={blo.round(4).tolist()} hi={bhi.round(4).tolist()}"
                " overlaps the base at the origin"
            )


def make_tasks(
    positions,
    directions,
    obstacles=None,
    eps_p: float | Sequence[float] = 0.1,
    eps_n: float | Sequence[float] = 0.1,
    edge: float = CELL,
    check_space: bool = True,
) -> Tasks:
    """Build validated Tasks from arrays of shape [T, 3] (positions [m], unit directions).

    obstacles: None; cube centres [K, 3] (edge `edge` [m]) or an occupancy grid [8, 8, 4]
    shared by all tasks; or a list of T such specs (one per task). Raises TaskError naming the
    field and value for NaNs, zero or non-unit directions, targets outside the task space,
    obstacles overlapping the base, bad tolerances and empty task lists."""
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
    T = pos.shape[0]
    norms = np.linalg.norm(dirs, axis=1)
    for t in range(T):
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
    dirs = dirs / norms[:, None]
    eps_p_arr = np.broadcast_to(_as_float(eps_p, "eps_p"), (T,)).copy()
    eps_n_arr = np.broadcast_to(_as_float(eps_n, "eps_n"), (T,)).copy()
    for name, arr in (("eps_p", eps_p_arr), ("eps_n", eps_n_arr)):
        bad = np.flatnonzero(arr <= 0)
        if len(bad):
            raise TaskError(f"{name}[{bad[0]}]: tolerance must be > 0, got {arr[bad[0]]}")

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
    K = max(1, max(len(b) for b in boxes))
    box_lo = np.zeros((T, K, 3))
    box_hi = np.zeros((T, K, 3))
    box_mask = np.zeros((T, K), dtype=bool)
    for t, b in enumerate(boxes):
        box_lo[t, : len(b)], box_hi[t, : len(b)], box_mask[t, : len(b)] = b[:, 0], b[:, 1], True
    return Tasks(
        position=pos,
        direction=dirs,
        eps_p=eps_p_arr,
        eps_n=eps_n_arr,
        box_lo=box_lo,
        box_hi=box_hi,
        box_mask=box_mask,
    )


def load_tasks(path: str | Path) -> Tasks:
    """Read a task file (JSON; format in the README). Errors name the file and field."""
    path = Path(path)
    data = read_json(path, TaskError)
    try:
        return _tasks_from_json(data)
    except TaskError as e:
        raise TaskError(f"{path}: {e}") from None


def _tasks_from_json(data) -> Tasks:
    if not isinstance(data, dict):
        raise TaskError(
            f"top level must be an object with a 'tasks' list, got {type(data).__name__}"
        )
    unknown = set(data) - {"tasks", "eps_p", "eps_n", "obstacles", "edge", "description", "name"}
    if unknown:
        raise TaskError(f"unknown top-level keys {sorted(unknown)}")
    items = data.get("tasks")
    if not isinstance(items, list):
        raise TaskError("tasks: must be a list of {position, direction} objects")
    if not items:
        raise TaskError("tasks: the task list is empty")
    pos, dirs, eps_p, eps_n, obs = [], [], [], [], []
    for i, it in enumerate(items):
        if not isinstance(it, dict):
            raise TaskError(f"tasks[{i}]: must be an object, got {it!r}")
        for key in ("position", "direction"):
            if key not in it:
                raise TaskError(f"tasks[{i}].{key}: missing")
            v = it[key]
            arr = _as_float(v, f"tasks[{i}].{key}")
            if arr.shape != (3,):
                raise TaskError(f"tasks[{i}].{key}: expected 3 numbers, got {v!r}")
        unknown = set(it) - {"position", "direction", "eps_p", "eps_n", "obstacles", "name"}
        if unknown:
            raise TaskError(f"tasks[{i}]: unknown keys {sorted(unknown)}")
        pos.append(it["position"])
        dirs.append(it["direction"])
        eps_p.append(it.get("eps_p", data.get("eps_p", 0.1)))
        eps_n.append(it.get("eps_n", data.get("eps_n", 0.1)))
        shared = _boxes_of(data.get("obstacles"), "obstacles", data.get("edge", CELL))
        own = _boxes_of(it.get("obstacles"), f"tasks[{i}].obstacles", data.get("edge", CELL))
        obs.append(
            {"boxes": np.concatenate([shared, own]).tolist()} if len(shared) + len(own) else None
        )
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
            if not isinstance(val, int | float) or not np.isfinite(val) or val <= 0:
                raise TaskError(f"tasks[{i}].{name}: tolerance must be a number > 0, got {val!r}")
    return make_tasks(p, d, obstacles=obs, eps_p=eps_p, eps_n=eps_n)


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
        b = tasks.boxes(t)
        if len(b):
            item["obstacles"] = {"boxes": b.tolist()}
        out.append(item)
    return {"tasks": out}


def _cell_of(p: np.ndarray) -> np.ndarray:
    idx = np.floor((p - TASK_SPACE_LO) / CELL).astype(int)
    return np.clip(idx, 0, np.asarray(GRID_SHAPE) - 1)


def sample_tasks(
    key: jax.Array,
    n: int,
    p_o: float = 0.005,
    eps_p: float = 0.1,
    eps_n: float = 0.1,
    lo=TARGET_LO,
    hi=TARGET_HI,
    direction=None,
) -> Tasks:
    """n random tasks: targets uniform in [lo, hi] [m], directions uniform on the sphere (or the
    given fixed unit `direction`), each grid cell occupied with probability p_o, never a cell
    overlapping the base nor the target's cell."""
    kp, kd, ko = jax.random.split(key, 3)
    pos = np.asarray(jax.random.uniform(kp, (n, 3), minval=jnp.asarray(lo), maxval=jnp.asarray(hi)))
    if direction is None:
        d = np.asarray(jax.random.normal(kd, (n, 3)), dtype=np.float64)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
    else:
        d = np.broadcast_to(np.asarray(direction, dtype=np.float64), (n, 3)).copy()
    occ = np.asarray(jax.random.uniform(ko, (n, *GRID_SHAPE))) < p_o
    base_cells = np.zeros(GRID_SHAPE, dtype=bool)
    cells_lo = TASK_SPACE_LO + np.argwhere(np.ones(GRID_SHAPE)) * CELL
    overlap = np.all(cells_lo < BASE_KEEPOUT[1], axis=1) & np.all(
        cells_lo + CELL > BASE_KEEPOUT[0], axis=1
    )
    base_cells[tuple(np.argwhere(np.ones(GRID_SHAPE))[overlap].T)] = True
    occ &= ~base_cells
    for t in range(n):
        occ[(t, *_cell_of(pos[t]))] = False
    return make_tasks(pos, d, obstacles=occ, eps_p=eps_p, eps_n=eps_n)


# ------------------------------------------------------------------------------ box helpers

BOX_BUCKETS = (1, 4, 8, 16, 32, 64, 128, 256)  # padded obstacle counts: one compile per bucket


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

"""Inputs of a workspace map: tolerances, tool directions and sampling regions, obstacle
scenes, PRNG keys, and the targets themselves (sampled, from Tasks, or given as arrays)."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import program_cache
from modarm_jax.errors import ModarmError, TaskError, WorkspaceError
from modarm_jax.host import check_int, check_number, read_json
from modarm_jax.tasks import (
    BASE_KEEPOUT,
    CELL,
    GRID_SHAPE,
    TASK_SPACE_HI,
    TASK_SPACE_LO,
    Tasks,
    check_payloads,
    grid_to_boxes,
    load_tasks,
    make_tasks,
)

__all__ = [
    "check_positive",
    "parse_direction",
    "parse_region",
    "sample_targets",
    "obstacle_boxes",
    "random_obstacles",
    "load_obstacles",
]

_SAMPLE_BLOCK = 8192  # targets per sampling call: one fixed shape, so prefixes are bit-stable


# ---------------------------------------------------------------------------------- inputs


def check_positive(field: str, value) -> float:
    """`value` as a float when it is a finite number > 0 (not a bool), else WorkspaceError
    naming `field` (host.check_number)."""
    return check_number(field, value, 0.0, None, WorkspaceError, lo_open=True)


def parse_direction(value, field: str = "direction") -> np.ndarray:
    """A fixed tool direction from "x,y,z" or 3 numbers -> unit vector [3] (any non-zero norm)."""
    raw = value
    if isinstance(value, str):
        parts = [p for p in value.replace(" ", ",").split(",") if p]
        try:
            value = [float(p) for p in parts]
        except ValueError:
            raise WorkspaceError(f"{field}: expected 3 numbers x,y,z, got {raw!r}") from None
    try:
        d = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise WorkspaceError(f"{field}: expected 3 numbers x,y,z, got {raw!r}") from None
    if d.shape != (3,):
        raise WorkspaceError(f"{field}: expected 3 numbers x,y,z, got {raw!r}")
    if not np.all(np.isfinite(d)):
        raise WorkspaceError(f"{field}: NaN or infinite value in {raw!r}")
    norm = float(np.linalg.norm(d))
    if norm < 1e-9:
        raise WorkspaceError(f"{field}: zero direction {raw!r}")
    return d / norm


def parse_region(value, field: str = "region") -> np.ndarray:
    """Sampling box from "x0,y0,z0,x1,y1,z1" or [[x0,y0,z0],[x1,y1,z1]] -> [2,3] [m]."""
    raw = value
    if isinstance(value, str):
        try:
            value = [float(p) for p in value.replace(" ", ",").split(",") if p]
        except ValueError:
            raise WorkspaceError(
                f"{field}: expected 6 numbers x0,y0,z0,x1,y1,z1, got {raw!r}"
            ) from None
    try:
        r = np.asarray(value, dtype=np.float64).reshape(2, 3)
    except (TypeError, ValueError):
        raise WorkspaceError(
            f"{field}: expected 6 numbers x0,y0,z0,x1,y1,z1, got {raw!r}"
        ) from None
    if not np.all(np.isfinite(r)) or np.any(r[0] >= r[1]):
        raise WorkspaceError(f"{field}: needs finite lo < hi on every axis, got {raw!r}")
    return r


def as_key(key) -> jax.Array:
    """A PRNG key from a key, an int seed, or None (seed 0): program_cache.as_key, whose
    ModarmError becomes a WorkspaceError."""
    try:
        return program_cache.as_key(key)
    except ModarmError as e:
        raise WorkspaceError(str(e)) from None


def stage_keys(key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(sampling key, stage-1 key, stage-2 key). Target i of stage s starts from the IK starts
    of the key fold_in(stage key, i): answers depend on the target index only."""
    k = jax.random.split(key, 3)
    return k[0], k[1], k[2]


# ------------------------------------------------------------------------------ obstacles


def _base_cells() -> np.ndarray:
    """Grid cells [8,8,4] bool that overlap the base keep-out box."""
    idx = np.argwhere(np.ones(GRID_SHAPE, dtype=bool))
    lo = TASK_SPACE_LO + idx * CELL
    hit = np.all(lo < BASE_KEEPOUT[1], axis=1) & np.all(lo + CELL > BASE_KEEPOUT[0], axis=1)
    out = np.zeros(GRID_SHAPE, dtype=bool)
    out[tuple(idx[hit].T)] = True
    return out


def obstacle_boxes(spec) -> np.ndarray:
    """One obstacle scene -> boxes [K,2,3] (lo, hi) [m]. spec: None; boxes [K,2,3]; cube centres
    [K,3] (edge 0.25 m); an occupancy grid [8,8,4]; or a dict {"cubes", "edge", "grid",
    "boxes"} as in task files. Validated like task obstacles (TaskError names the field)."""
    if spec is None:
        return np.zeros((0, 2, 3))
    if not isinstance(spec, dict):
        try:
            arr = np.asarray(spec)
        except (TypeError, ValueError):
            raise WorkspaceError(f"obstacles: cannot read {spec!r} as an array") from None
        if arr.size == 0:
            return np.zeros((0, 2, 3))
        if arr.shape == GRID_SHAPE:
            spec = {"grid": arr.tolist()}
        elif arr.ndim == 3 and arr.shape[1:] == (2, 3):
            spec = {"boxes": arr.tolist()}
        elif arr.ndim == 2 and arr.shape[1] == 3:
            spec = {"cubes": arr.tolist()}
        else:
            raise WorkspaceError(
                f"obstacles: expected boxes [K,2,3], cube centres [K,3] or an occupancy grid "
                f"{GRID_SHAPE}, got shape {arr.shape}"
            )
    probe = make_tasks([[0.0, 0.0, 0.5]], [[0.0, 0.0, 1.0]], obstacles=spec)
    return probe.boxes(0)


def random_obstacles(key: jax.Array, p: float) -> np.ndarray:
    """A random scene: each cell of the 8 x 8 x 4 grid occupied with probability p, never a cell
    overlapping the base; returned as boxes [K,2,3] [m]."""
    if isinstance(p, bool) or not isinstance(p, int | float) or not 0.0 <= p <= 1.0:
        raise WorkspaceError(f"p_obstacle: must be a probability in [0, 1], got {p!r}")
    occ = np.asarray(jax.random.uniform(as_key(key), GRID_SHAPE)) < p
    return grid_to_boxes(occ & ~_base_cells())


def load_obstacles(path: str | Path) -> np.ndarray:
    """Obstacle scene from JSON: a task file (all its tasks must share one scene), an occupancy
    grid [8,8,4], cube centres [K,3], or a dict {"cubes"/"grid"/"boxes"/"edge"} (optionally
    under "obstacles"). Returns boxes [K,2,3] [m]; errors name the file."""
    path = Path(path)
    data = read_json(path, WorkspaceError, prefix="obstacles: ")
    if isinstance(data, dict) and "tasks" in data:
        tasks = load_tasks(path)
        scenes = [tasks.boxes(t) for t in range(len(tasks))]
        if any(not np.array_equal(b, scenes[0]) for b in scenes[1:]):
            raise WorkspaceError(
                f"obstacles: {path}: its tasks have different obstacles; give one scene here, "
                "or evaluate the task file itself with --tasks"
            )
        return scenes[0]
    if isinstance(data, dict) and "obstacles" in data:
        inner = data["obstacles"]
        if isinstance(inner, dict) and "edge" in data and "edge" not in inner:
            inner = {**inner, "edge": data["edge"]}
        elif not isinstance(inner, dict) and "edge" in data:
            inner = {"cubes": inner, "edge": data["edge"]}
        data = inner
    try:
        return obstacle_boxes(data)
    except TaskError as e:
        raise WorkspaceError(f"obstacles: {path}: {e}") from None


# -------------------------------------------------------------------------------- sampling


@functools.partial(jax.jit, static_argnames=("fixed",))
def _sample_block(key, index, lo, hi, direction, fixed: bool):
    def one(i):
        kp, kd = jax.random.split(jax.random.fold_in(key, i))
        p = lo + (hi - lo) * jax.random.uniform(kp, (3,), jnp.float32)
        if fixed:
            return p, direction
        d = jax.random.normal(kd, (3,), jnp.float32)
        return p, d / jnp.maximum(jnp.linalg.norm(d), 1e-12)

    return jax.vmap(one)(index)


def sample_targets(
    key: jax.Array, n: int, lo=TASK_SPACE_LO, hi=TASK_SPACE_HI, direction=None
) -> tuple[np.ndarray, np.ndarray]:
    """n targets: positions [n,3] uniform in the box [lo, hi] [m], directions [n,3] uniform on
    the unit sphere (or the fixed `direction`, normalised), float32 numpy.

    Target i depends only on (key, i): the first m targets of n are sample_targets(key, m)."""
    n = check_int("targets", n, 1, error=WorkspaceError)
    region = parse_region([lo, hi])
    fixed = direction is not None
    d = parse_direction(direction) if fixed else np.zeros(3)
    pos = np.empty((n, 3), np.float32)
    dirs = np.empty((n, 3), np.float32)
    block = _SAMPLE_BLOCK
    args = (jnp.asarray(region[0], jnp.float32), jnp.asarray(region[1], jnp.float32))
    for start in range(0, n, block):
        k = min(block, n - start)
        index = jnp.arange(start, start + block, dtype=jnp.int32)
        p, dd = _sample_block(key, index, *args, jnp.asarray(d, jnp.float32), fixed)
        pos[start : start + k] = np.asarray(p)[:k]
        dirs[start : start + k] = np.asarray(dd)[:k]
    return pos, dirs


def target_arrays(targets, k_sample, region, direction, eps_p, eps_n, payload=0.0):
    """The targets of `workspace_map` (a count, Tasks, or (positions, directions)) -> pos [N,3],
    dirs [N,3] float32, eps_p, eps_n, payloads [N] float32 [kg], and the tasks' boxes (lo, hi,
    mask) or None. A count samples in `region` with k_sample and the fixed `direction` (or
    None). Tasks carry their own payloads; the others get `payload` (one number or one per
    target)."""
    pos, dirs, ep, en, boxes = _target_arrays(targets, k_sample, region, direction, eps_p, eps_n)
    if isinstance(targets, Tasks):
        if np.any(np.asarray(payload) != 0):
            raise WorkspaceError("payload: Tasks carry their own payload field; give it there")
        pay = np.asarray(targets.payload, np.float32)
    else:
        pay = check_payloads(payload, len(pos), error=WorkspaceError).astype(np.float32)
    return pos, dirs, ep, en, pay, boxes


def _target_arrays(targets, k_sample, region, direction, eps_p, eps_n):
    """target_arrays without the payloads."""
    if isinstance(targets, Tasks):
        pos = np.asarray(targets.position, np.float32)
        dirs = np.asarray(targets.direction, np.float32)
        ep = np.asarray(targets.eps_p, np.float32)
        en = np.asarray(targets.eps_n, np.float32)
        lo, hi, m = (np.asarray(x) for x in (targets.box_lo, targets.box_hi, targets.box_mask))
        boxes = (lo, hi, m) if m.any() else None
    elif isinstance(targets, int | np.integer) and not isinstance(targets, bool):
        n = check_int("targets", targets, 1, error=WorkspaceError)
        pos, dirs = sample_targets(k_sample, n, region[0], region[1], direction)
        ep = np.full(n, eps_p, np.float32)
        en = np.full(n, eps_n, np.float32)
        boxes = None
    elif isinstance(targets, Sequence) and len(targets) == 2:
        pos = np.asarray(targets[0], np.float64)
        dirs = np.asarray(targets[1], np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) == 0:
            raise WorkspaceError(f"targets: positions must have shape [N,3], got {pos.shape}")
        if dirs.shape != pos.shape:
            raise WorkspaceError(f"targets: directions must have shape {pos.shape}, got "
                                 f"{dirs.shape}")  # fmt: skip
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(dirs))):
            raise WorkspaceError("targets: NaN or infinite value in positions or directions")
        norm = np.linalg.norm(dirs, axis=1)
        if np.any(norm < 1e-9):
            i = int(np.argmin(norm))
            raise WorkspaceError(f"targets: zero direction at index {i}: {dirs[i].tolist()}")
        pos, dirs = pos.astype(np.float32), (dirs / norm[:, None]).astype(np.float32)
        ep = np.full(len(pos), eps_p, np.float32)
        en = np.full(len(pos), eps_n, np.float32)
        boxes = None
    else:
        raise WorkspaceError(
            f"targets: give a count, Tasks, or (positions, directions), got {type(targets).__name__}"
        )
    return pos, dirs, ep, en, boxes

"""Random tasks: targets in a box, random or fixed directions, random obstacle cells; targets
are sampled in x, y in [-0.5, 0.5], z in [0, 1] m by default."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import program_cache
from modarm_jax.errors import TaskError
from modarm_jax.host import check_int, check_number, check_numbers
from modarm_jax.tasks.obstacles import BASE_KEEPOUT, CELL, GRID_SHAPE, TASK_SPACE_HI, TASK_SPACE_LO
from modarm_jax.tasks.task_set import Tasks, make_tasks

__all__ = ["sample_tasks", "TARGET_LO", "TARGET_HI"]

TARGET_LO = np.array([-0.5, -0.5, 0.0])  # [m] default sampling region of targets
TARGET_HI = np.array([0.5, 0.5, 1.0])


def _cell_of(p: np.ndarray) -> np.ndarray:
    idx = np.floor((p - TASK_SPACE_LO) / CELL).astype(int)
    return np.clip(idx, 0, np.asarray(GRID_SHAPE) - 1)


def _region(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """The sampling box lo, hi [3] [m]: finite, lo < hi on every axis, inside the task space
    (TaskError naming lo / hi and the values)."""
    out = []
    for name, v in (("lo", lo), ("hi", hi)):
        arr = check_numbers(name, v, error=TaskError)
        if arr.shape != (3,):
            raise TaskError(f"{name}: expected 3 numbers x, y, z [m], got {v!r}")
        if np.any(arr < TASK_SPACE_LO) or np.any(arr > TASK_SPACE_HI):
            raise TaskError(f"{name}: {arr.tolist()} is outside the task space "
                            f"{TASK_SPACE_LO.tolist()}..{TASK_SPACE_HI.tolist()} m")  # fmt: skip
        out.append(arr)
    if np.any(out[0] >= out[1]):
        raise TaskError(f"lo, hi: need lo < hi on every axis, got {out[0].tolist()}, "
                        f"{out[1].tolist()}")  # fmt: skip
    return out[0], out[1]


def _direction(direction) -> np.ndarray:
    """A fixed tool direction [3] as a unit vector (TaskError naming it when not 3 finite
    numbers of non-zero length)."""
    d = check_numbers("direction", direction, error=TaskError)
    if d.shape != (3,):
        raise TaskError(f"direction: expected 3 numbers x, y, z, got {direction!r}")
    norm = float(np.linalg.norm(d))
    if norm < 1e-9:
        raise TaskError(f"direction: zero direction {d.tolist()}")
    return d / norm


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
    overlapping the base nor the target's cell. key: PRNG key or int seed."""
    n = check_int("n", n, 1, error=TaskError)
    p_o = check_number("p_o", p_o, 0.0, 1.0, TaskError)
    for name, eps in (("eps_p", eps_p), ("eps_n", eps_n)):
        check_number(name, eps, 0.0, None, TaskError, lo_open=True)
    lo, hi = _region(lo, hi)
    fixed = None if direction is None else _direction(direction)
    kp, kd, ko = jax.random.split(program_cache.as_key(key), 3)
    pos = np.asarray(jax.random.uniform(kp, (n, 3), minval=jnp.asarray(lo), maxval=jnp.asarray(hi)))
    if fixed is None:
        d = np.asarray(jax.random.normal(kd, (n, 3)), dtype=np.float64)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
    else:
        d = np.broadcast_to(fixed, (n, 3)).copy()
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

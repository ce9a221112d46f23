"""Q-guided beam search over partial designs: what a Q-network sees of the tasks
(TaskFeatures), the Q-function's signature (QFn) and the search itself."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import struct
from modarm_jax.errors import ModarmError
from modarm_jax.host import to_device
from modarm_jax.kinematics import ModuleTables
from modarm_jax.objective import NMAX
from modarm_jax.tasks import Tasks, tasks_occupancy

__all__ = ["TaskFeatures", "task_features", "BeamResult", "QFn", "beam_search"]


@struct.dataclass
class TaskFeatures:
    """What a Q-network sees of the tasks: task [T,6] (target position [m], unit direction),
    occupancy [T,8,8,4] bool (grid cells overlapped by an obstacle box) and weight [T], each
    row's weight in a mean over the tasks (1/T; 0 for padding rows)."""

    task: jax.Array
    occupancy: jax.Array
    weight: jax.Array


def task_features(tasks: Tasks, num_rows: int | None = None) -> TaskFeatures:
    """Task features of every task (occupancy grid cells over [-1,1]x[-1,1]x[0,1] m, 0.25 m),
    padded to num_rows rows (copies of task 0 with weight 0; None: no padding)."""
    T = len(tasks)
    occ = tasks_occupancy(tasks)
    task = np.concatenate([np.asarray(tasks.position), np.asarray(tasks.direction)], -1)
    weight = np.full(T, 1.0 / T)
    if num_rows is not None and num_rows > T:
        idx = np.concatenate([np.arange(T), np.zeros(num_rows - T, np.int64)])
        task, occ, weight = task[idx], occ[idx], np.where(np.arange(num_rows) < T, weight[idx], 0)
    return TaskFeatures(
        task=to_device(task.reshape(-1, 6), np.float32),
        occupancy=to_device(occ),
        weight=to_device(weight, np.float32),
    )


class BeamResult(NamedTuple):
    """Complete designs found by the beam search: modules [C,Nmax] int32 (-1 padded), value [C]
    (the Q-value of the action that completed each design), best first."""

    modules: np.ndarray
    value: np.ndarray


QFn = Callable[[jax.Array, TaskFeatures], jax.Array]
_Beam = list[tuple[tuple[int, ...], float]]  # partial designs (module indices) and their Q


def beam_search(
    q_fn: QFn,
    tables: ModuleTables,
    tasks: Tasks | TaskFeatures,
    beam_width: int = 8,
    max_modules: int = NMAX,
    max_candidates: int | None = None,
    follow: np.ndarray | None = None,
) -> BeamResult:
    """Q-guided beam search over partial designs.

    q_fn(partial_modules [B,Nmax] int32 (-1 padded), features: TaskFeatures) -> Q [B,M]: the
    value of appending each module (for several tasks, e.g. the mean Q over them). B is always
    beam_width (padded with copies), so a jitted q_fn compiles once. Each step expands every
    partial design in the beam by every valid module (base first, then non-bases; at the last
    slot only end-effectors); children ending in an end-effector are complete candidates, the
    best beam_width incomplete children (by Q) form the next beam. follow: optional [M,M] bool
    connector rules (Library.follow_matrix): after module i only modules j with follow[i, j].
    Returns up to max_candidates complete designs sorted by Q."""
    if beam_width < 1:
        raise ModarmError(f"beam_search: beam_width must be >= 1, got {beam_width}")
    feats = tasks if isinstance(tasks, TaskFeatures) else task_features(tasks)
    jitted = hasattr(q_fn, "lower")  # a jitted q_fn takes the numpy array as it is
    is_base = np.asarray(tables.is_base)
    is_end = np.asarray(tables.is_end_effector)
    M = is_base.shape[0]
    beam: _Beam = [((), 0.0)]
    done: dict[tuple[int, ...], float] = {}
    for depth in range(max_modules):
        if not beam:
            break
        part = _padded(beam, beam_width)
        q = np.asarray(q_fn(part if jitted else jnp.asarray(part), feats), dtype=np.float64)
        if q.shape != (beam_width, M):
            raise ModarmError(
                f"beam_search: q_fn returned shape {q.shape}, expected {(beam_width, M)}"
            )
        kids = _expand(beam, q, depth, max_modules, is_base, is_end, follow, done)
        kids.sort(key=lambda kv: (-kv[1], kv[0]))
        beam = kids[:beam_width]
    return _complete(done, max_candidates)


def _padded(beam: _Beam, beam_width: int) -> np.ndarray:
    """The beam's partial designs as [beam_width, Nmax] int32 (-1 padded; copies of the first
    fill the missing rows)."""
    part = np.full((beam_width, NMAX), -1, np.int32)
    for i, (d, _) in enumerate(beam):
        part[i, : len(d)] = d
    part[len(beam) :] = part[0]
    return part


def _expand(
    beam: _Beam,
    q: np.ndarray,
    depth: int,
    max_modules: int,
    is_base: np.ndarray,
    is_end: np.ndarray,
    follow: np.ndarray | None,
    done: dict[tuple[int, ...], float],
) -> _Beam:
    """Every valid child of every partial design at this depth: those ending in an end-effector
    go into done (the best Q of each), the others are returned with their Q."""
    kids = []
    for i, (d, _) in enumerate(beam):
        if depth == 0:
            mask = is_base
        elif depth == max_modules - 1:
            mask = ~is_base & is_end
        else:
            mask = ~is_base
        if follow is not None and depth > 0:
            mask = mask & np.asarray(follow, bool)[d[-1]]
        for a in np.flatnonzero(mask):
            child = (*d, int(a))
            if is_end[a]:
                done[child] = max(done.get(child, -np.inf), float(q[i, a]))
            else:
                kids.append((child, float(q[i, a])))
    return kids


def _complete(done: dict[tuple[int, ...], float], max_candidates: int | None) -> BeamResult:
    """Up to max_candidates complete designs, best Q first (ties by module indices)."""
    items = sorted(done.items(), key=lambda kv: (-kv[1], kv[0]))[:max_candidates]
    mods = np.full((len(items), NMAX), -1, np.int32)
    for i, (d, _) in enumerate(items):
        mods[i, : len(d)] = d
    return BeamResult(modules=mods, value=np.array([v for _, v in items]))

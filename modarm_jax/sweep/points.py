"""Points: every grid coordinate x every seed of a `Sweep`, each with a stable id (a hash of
everything that sets its training)."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from modarm_jax.host import to_jsonable
from modarm_jax.kinematics import module_tables
from modarm_jax.library import Library
from modarm_jax.rl import HParams, TrainConfig
from modarm_jax.rl import dqn as dqn
from modarm_jax.sweep.grid import PER_ONLY, Sweep, apply_values
from modarm_jax.tasks import load_tasks, tasks_occupancy

__all__ = ["Point", "point_id", "train_context", "expand", "unique_points"]


@dataclasses.dataclass(frozen=True)
class Point:
    """One training run: static config, hyperparameters, seed and its grid coordinates (the
    values the grid gave it; duplicates of one id differ only here)."""

    id: str
    config: TrainConfig
    hparams: HParams
    seed: int
    coords: tuple[tuple[str, Any], ...]


def digest(*parts) -> str:
    """16 hex digits of the SHA-256 of `parts`: bytes as they are, arrays by dtype, shape and
    contents, anything else as sorted JSON."""
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, bytes):
            h.update(p)
        elif isinstance(p, np.ndarray | jax.Array):
            a = np.ascontiguousarray(np.asarray(p))
            h.update(str((a.dtype, a.shape)).encode() + a.tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True).encode())
    return h.hexdigest()[:16]


def point_id(config: TrainConfig, hp: HParams, seed: int, context: str = "") -> str:
    """Stable hash of everything that sets a point's training: the static config (chunk_size
    aside: chunking does not change results), the hyperparameters, the seed and `context`
    (library, training tasks and IK starts; see `train_context`)."""
    cfg = dataclasses.asdict(config)
    cfg.pop("chunk_size")
    return digest({"config": cfg, "hparams": to_jsonable(hp), "seed": seed, "ctx": context})


def train_context(library: Library, sweep: Sweep) -> str:
    """Fingerprint of the library's module tables, the training tasks and the IK starts."""
    leaves = jax.tree.leaves(module_tables(library))
    follow = getattr(library, "follow_matrix", None)
    parts: list[Any] = [list(library.names), *leaves, sweep.ik_restarts]
    if follow is not None:
        parts.append(np.asarray(follow))
    if sweep.train_tasks is not None:
        t = load_tasks(sweep.train_tasks)
        parts += [t.position, t.direction, t.eps_p, t.eps_n, tasks_occupancy(t)]
    return digest(*parts)


def expand(sweep: Sweep, context: str = "") -> list[Point]:
    """Every grid coordinate x every seed, in grid order (sub-grid, axes, seeds last). Points
    whose only difference is a parameter without effect (alpha/beta/priority_eps without PER)
    share one id; see `unique_points`."""
    out = []
    for grid in sweep.grids:
        names = [a for a, _ in grid]
        for values in itertools.product(*(v for _, v in grid)):
            coords = tuple(zip(names, values, strict=True))
            config, hp = apply_values(sweep.config, sweep.hparams, dict(coords))
            if not dqn.algo_flags(config.algo)[1]:
                hp = hp.replace(**{k: getattr(sweep.hparams, k) for k in PER_ONLY})
            for s in sweep.seeds:
                out.append(Point(point_id(config, hp, s, context), config, hp, s, coords))
    return out


def unique_points(points: Sequence[Point]) -> list[Point]:
    """The first point of every id, in order."""
    seen: dict[str, Point] = {}
    for p in points:
        seen.setdefault(p.id, p)
    return list(seen.values())

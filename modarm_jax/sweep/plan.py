"""The plan of a sweep: compile groups (one static TrainConfig each), blocks of equal size, the
label and replay memory of a group, and the hyperparameters of a block stacked for vmap."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import numpy as np

from modarm_jax.rl import HParams, TrainConfig
from modarm_jax.rl import dqn as dqn
from modarm_jax.rl import replay as replay
from modarm_jax.sweep.points import Point, unique_points

__all__ = [
    "compile_groups",
    "block_size",
    "make_blocks",
    "group_label",
    "replay_bytes",
    "stack_hparams",
]


def compile_groups(points: Sequence[Point]) -> dict[TrainConfig, list[Point]]:
    """Unique points grouped by static TrainConfig (one compiled program per group)."""
    groups: dict[TrainConfig, list[Point]] = {}
    for p in unique_points(points):
        groups.setdefault(p.config, []).append(p)
    return groups


def block_size(n: int, block: int) -> int:
    """Points per block for a group of n points: ceil(n / block) blocks of equal size (at most
    `block`), i.e. as little padding as possible."""
    return -(-n // -(-n // block))


def make_blocks(points: Sequence[Point], size: int) -> list[tuple[list[Point], int]]:
    """Blocks of `size` points: (points, number of real points). A short last block repeats
    its last point, so every block of a group runs the same compiled program (the padding's
    results are dropped). The driver sizes the blocks of a group by all its points
    (`block_size`), finished or not, so a resumed sweep reuses the same program."""
    out = []
    for i in range(0, len(points), size):
        chunk = list(points[i : i + size])
        out.append((chunk + [chunk[-1]] * (size - len(chunk)), len(chunk)))
    return out


def group_label(config: TrainConfig, base: TrainConfig) -> str:
    """algo plus every static field that differs from the sweep's base config."""
    diff = [
        f"{f.name}={getattr(config, f.name)}"
        for f in dataclasses.fields(TrainConfig)
        if f.name not in ("algo", "chunk_size") and getattr(config, f.name) != getattr(base, f.name)
    ]
    return " ".join([config.algo, *diff])


def replay_bytes(config: TrainConfig, num_slots: int = 15, grid_shape=(8, 8, 4)) -> int:
    """Replay memory of one point [bytes] (storage + sum tree), from shapes only."""
    ex = replay.transition_example(num_slots, grid_shape)
    prioritized = dqn.algo_flags(config.algo)[1]
    st = jax.eval_shape(lambda: replay.init(config.replay_capacity, ex, prioritized=prioritized))
    return int(sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(st)))


def stack_hparams(hparams: Sequence[HParams]) -> HParams:
    """[P] HParams -> one HParams whose every leaf is a float32 array [P] (vmappable)."""
    return jax.tree.map(lambda *xs: np.asarray(xs, np.float32), *hparams)

"""Collision checks of the solver's collision spheres: against boxes, an occupancy grid and the
floor, for one chain at q (readable kinematics) or for all lanes of a solve (packed chain)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import struct
from modarm_jax.ik.config import Boxes
from modarm_jax.ik.fastmath import fused_outputs, sincos
from modarm_jax.ik.kernel import SLOT_ROWS, mat_mat, mat_vec, spin, vec_add
from modarm_jax.kinematics import Chain, sphere_centres

__all__ = [
    "collides",
    "Grid",
    "grid_collides",
    "lane_collision_free",
    "lanes_centres",
    "lanes_floor_free",
    "lanes_frames",
    "lanes_last",
    "lanes_points",
    "lanes_sphere_centres",
]


def collides(centres: jax.Array, radius: jax.Array, boxes: Boxes) -> jax.Array:
    """True when any sphere (radius > 0) intersects an active box. centres [P,3], radius [P].
    One coordinate at a time ([P,K] arrays, no reduction over the size-3 axis): ~13x faster on
    CPU than the [P,K,3] form."""
    d2 = 0.0
    for a in range(3):
        c, lo, hi = centres[:, a][:, None], boxes.lo[None, :, a], boxes.hi[None, :, a]
        d = jnp.maximum(jnp.maximum(lo - c, c - hi), 0.0)
        d2 = d2 + d * d  # [P,K]
    r2 = jnp.where(radius > 0, radius * radius, -1.0)[:, None]  # radius 0: never a hit
    return jnp.any((d2 < r2) & boxes.mask[None, :])


@struct.dataclass
class Grid:
    """Obstacles as an occupancy grid: occupancy [..., nx, ny, nz] bool, cells of edge `cell`
    [m] from the corner `lo` [m] (default: the paper's 8 x 8 x 4 grid of 0.25 m cells over
    [-1, 1] x [-1, 1] x [0, 1]). Checked exactly (any radius) against the occupied cells
    only, a few at a time, so a sparse grid costs little."""

    occupancy: jax.Array
    lo: tuple[float, float, float] = struct.field(pytree_node=False, default=(-1.0, -1.0, 0.0))
    cell: float = struct.field(pytree_node=False, default=0.25)


_GRID_CHUNK = 8  # occupied cells tested per pass of grid_collides


def grid_collides(centres: jax.Array, radius: jax.Array, grid: Grid) -> jax.Array:
    """True when any sphere (radius > 0) intersects an occupied cell (closed box). centres [P,3].

    The occupied cells are packed to the front (cumsum compaction) and tested as boxes
    _GRID_CHUNK at a time by `collides`, for ceil(occupied / _GRID_CHUNK) passes: dense
    arithmetic instead of a gather per sphere and neighbouring cell, ~8x faster on CPU for the
    sparse grids of the paper's tasks. Under vmap the pass count is the batch's maximum."""
    shape = grid.occupancy.shape[-3:]
    flat = grid.occupancy.reshape(-1)
    n, ch = flat.shape[0], _GRID_CHUNK
    corner = np.stack(np.meshgrid(*(np.arange(k) for k in shape), indexing="ij"), axis=-1)
    corner = corner.reshape(-1, 3) * grid.cell + np.asarray(grid.lo)  # [n,3] cell corners
    corner = jnp.asarray(np.concatenate([corner, np.zeros(((-n) % ch, 3))]), jnp.float32)
    occupied = flat.astype(jnp.int32)
    count = jnp.sum(occupied)
    slot = jnp.where(flat, jnp.cumsum(occupied) - 1, corner.shape[0])  # rank of each cell
    order = jnp.zeros((corner.shape[0],), jnp.int32)
    order = order.at[slot].set(jnp.arange(n, dtype=jnp.int32), mode="drop")

    def one_pass(t, hit):
        lo = corner[jax.lax.dynamic_slice(order, (t * ch,), (ch,))]  # [ch,3]
        valid = t * ch + jnp.arange(ch) < count
        return hit | collides(centres, radius, Boxes(lo, lo + grid.cell, valid))

    return jax.lax.fori_loop(0, (count + ch - 1) // ch, one_pass, jnp.bool_(False))


def free_given_centres(
    centres: jax.Array,
    radius: jax.Array,
    slot: jax.Array,
    boxes: Boxes | Grid | None,
    floor: bool,
) -> jax.Array:
    """No sphere (centres [P,3] [m], radius [P], frame slot [P]) inside an obstacle (active
    box or occupied grid cell) and, with `floor`, no sphere moved by a joint (frame >= 1) with
    its centre below z = 0 (the base and what is fixed to it stand on the floor)."""
    if boxes is None:
        free = jnp.bool_(True)
    elif isinstance(boxes, Grid):
        free = ~grid_collides(centres, radius, boxes)
    else:
        free = ~collides(centres, radius, boxes)
    if floor:
        moving = (slot > 0) & (radius > 0)
        free = free & ~jnp.any(moving & (centres[:, 2] < 0.0))
    return free


def lane_collision_free(
    chain: Chain, q: jax.Array, boxes: Boxes | Grid | None, floor: bool = True
) -> jax.Array:
    """`free_given_centres` for one chain at q [S] (the readable kinematics)."""
    centres = sphere_centres(chain, q)
    return free_given_centres(centres, chain.sphere_radius, chain.sphere_slot, boxes, floor)


def lanes_sphere_centres(chain: Chain, P: jax.Array, q_lanes: jax.Array) -> jax.Array:
    """Collision sphere centres [C, B, P, 3] [m] for joint values q_lanes [C, B, S] of the
    packed chain P (shared, or one per target b): the frames of lanes_frames, then one gather
    per sphere (the readable vmapped kinematics made ~90 kernels of per-slot slices and 3x3
    dots, each costing compile time)."""
    C, B, S = q_lanes.shape
    Fr = jnp.moveaxis(lanes_frames(P, q_lanes), (0, 1), (2, 3))  # [C, B, S+1, 12]
    slot = jnp.broadcast_to(chain.sphere_slot, (B, chain.sphere_slot.shape[-1]))
    G = jnp.take_along_axis(Fr, slot[None, :, :, None], axis=2)  # [C, B, P, 12]
    sp = jnp.broadcast_to(chain.sphere_pos, (B, *chain.sphere_pos.shape[-2:]))[None]
    return jnp.stack(
        [
            G[..., i] * sp[..., 0] + G[..., 3 + i] * sp[..., 1] + G[..., 6 + i] * sp[..., 2]
            + G[..., 9 + i]
            for i in range(3)
        ],
        axis=-1,
    )  # fmt: skip


def lanes_floor_free(
    chain: Chain,
    P: jax.Array,
    q_lanes: jax.Array,
    X: jax.Array | None = None,
    Fr: jax.Array | None = None,
) -> jax.Array:
    """[C, B] flags: no sphere moved by a joint (frame >= 1) with its centre below z = 0, for
    joint values q_lanes [C, B, S] of the packed chain P (shared, or one per target b), from the
    lanes' frames Fr or, for a shared chain, its sphere centres X [3, P, C, B]
    (lanes_centres) when given. Lanes stay the last axis and each sphere's frame is one row
    gather (lanes_points), ~3x faster on CPU than the per-lane centres of
    lanes_sphere_centres."""
    if X is None:
        Fr = lanes_frames(P, q_lanes) if Fr is None else Fr
        z = lanes_points(chain.sphere_pos, chain.sphere_slot, Fr)[2]
    else:
        z = X[2]
    moving = lanes_last((chain.sphere_slot > 0) & (chain.sphere_radius > 0), 1)
    return ~jnp.any(moving & (z < 0.0), axis=0)


def lanes_centres(chain: Chain, Fr: jax.Array) -> jax.Array:
    """The sphere centres [3, P, C, B] [m] of one shared chain (sphere arrays [P]) at the
    lanes' frames Fr [S+1, 12, C, B], computed once and kept in memory (an optimisation
    barrier) for the checks that read them: left to XLA, the centres are fused into every
    consumer, and the self-collision test then recomputes two centres per pair (~6x slower)."""
    return jax.lax.optimization_barrier(
        jnp.stack(lanes_points(chain.sphere_pos, chain.sphere_slot, Fr))
    )


def lanes_last(x: jax.Array, lead: int) -> jax.Array:
    """A chain field [*lead_shape] (shared) or [B, *lead_shape] (per target) as
    [*lead_shape, 1, B] or [*lead_shape, 1, 1]: broadcastable against [..., C, B]."""
    if x.ndim == lead:
        return x[(...,) + (None, None)]
    return jnp.moveaxis(x, 0, -1)[..., None, :]


def lanes_points(points: jax.Array, slot: jax.Array, Fr: jax.Array) -> tuple[jax.Array, ...]:
    """Points fixed to frames (points [P,3] in frame slot [P], shared; or [B,P,3] and [B,P]
    per target) in the world, as three [P, C, B] arrays, from the frames Fr [S+1, 12, C, B]."""
    if slot.ndim == 1:
        F = Fr[slot]  # [P, 12, C, B]: one row gather per point
    else:
        C = Fr.shape[2]
        idx = jnp.broadcast_to(slot.T[:, None, None, :], (slot.shape[1], 12, C, slot.shape[0]))
        F = jnp.take_along_axis(Fr, idx, axis=0)
    p = lanes_last(points, 2)  # [P, 3, 1, B|1]
    return tuple(
        F[:, i] * p[:, 0] + F[:, 3 + i] * p[:, 1] + F[:, 6 + i] * p[:, 2] + F[:, 9 + i]
        for i in range(3)
    )


def lanes_frames(P: jax.Array, q_lanes: jax.Array) -> jax.Array:
    """The frames F_0 (identity) .. F_S [S+1, 12, C, B] (rotation columns, then position) of
    all lanes at q_lanes [C, B, S] of the packed chain P: a scan over the slots (one small
    kernel per slot step; inactive slots at q = 0, as kinematics.frames)."""
    C, B, S = q_lanes.shape
    lane = P.shape[1:]
    slots = P[: SLOT_ROWS * S].reshape(S, SLOT_ROWS, *lane)

    def step(F, xs):
        row, s, co = xs
        R = (tuple(F[0:3]), tuple(F[3:6]), tuple(F[6:9]))
        RJ = mat_mat(R, tuple(tuple(row[3 * j + i] for i in range(3)) for j in range(3)))
        pJ = vec_add(tuple(F[9:12]), mat_vec(R, tuple(row[9 + i] for i in range(3))))
        cols = spin(RJ, s, co)
        # the 12 rows as the outputs of one kernel (as separate stack operands, each was a kernel
        # of its own: 12 per slot step)
        rows = (jnp.broadcast_to(v, (C, B)) for v in (*cols[0], *cols[1], *cols[2], *pJ))
        F = jnp.stack(fused_outputs(*rows))
        return F, F

    eye = jnp.asarray([1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0], jnp.float32)
    F0 = jnp.broadcast_to(eye[:, None, None], (12, C, B))
    # every slot's sin and cos in one kernel before the scan (in each step instead, the
    # solver's checks of 256-lane tiles ran ~15% slower)
    active = slots[:, 16].reshape(S, 1, -1) > 0  # [S, 1, B|1]
    s, co = sincos(jnp.where(active, jnp.moveaxis(q_lanes, -1, 0), 0.0))
    _, Fs = jax.lax.scan(step, F0, (slots, s, co))
    return jnp.concatenate([F0[None], Fs])

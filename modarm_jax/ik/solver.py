"""Batched damped-least-squares inverse kinematics for padded chains (position + tool direction).

Layout: inside the solver every scalar of the problem is its own array over the lanes
[restarts, targets] (structure of arrays, batch axis last) and the joint slots are unrolled in
Python, so that one DLS iteration compiles to a single XLA fusion (guarded by a test that counts
fusions). Per iteration and lane: forward kinematics, analytic geometric Jacobian, a 5-row task
error (3 position rows + the components of n_ee x n along the tool's x and y axes, so rotation
about the tool axis is free), a pull toward mid-range in the damped null space, and the damped
5x5 normal equations solved by an elementwise LDL^T. Iterates are unclamped and wrapped to
within pi of each joint's mid-range; lanes that are not yet a valid solution are re-seeded every
`reseed_every` iterations, and the limits are checked at the end. Tricks live in _fastmath.py.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from modarm_jax.host import tree_take
from modarm_jax.ik.fastmath import fused_outputs, recip, rsqrt, sincos, wrap_angle
from modarm_jax.kinematics import Chain
from modarm_jax.kinematics import forward as kinematics

__all__ = [
    "stage2_improves",
    "lane_collision_free",
    "collides",
    "grid_collides",
    "IKConfig",
    "IKParams",
    "IKResult",
    "Boxes",
    "Grid",
    "solve",
    "solve_two_stage",
    "dls_step",
]


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Static settings that shape the compiled program (hashable; a jit static argument).

    iterations: DLS iterations per lane (rounded up to a multiple of reseed_every); restarts:
    parallel starts per target; reseed_every: lanes that are neither a valid solution nor still
    converging inside the limits get a fresh start every this many iterations (0: never).
    stage2_*: used by solve_two_stage for the targets the first stage failed. floor: the plane
    z = 0 is an obstacle for every collision sphere moved by a joint. collision_candidates:
    per target, only the this many restarts with the smallest task error inside the limits
    get the (costly) collision check; a target is reported unreached when all of them collide
    even if a worse restart was free. 0 (or >= restarts) checks every restart.
    """

    iterations: int = 96
    restarts: int = 1
    reseed_every: int = 6
    stage2_restarts: int = 8
    stage2_iterations: int = 48
    stage2_min_batch: int = 64
    floor: bool = True
    collision_candidates: int = 2


@struct.dataclass
class IKParams:
    """Numeric solver settings (a pytree of floats; vmappable).

    damping: lambda^2 added to J J^T [m^2]; eps_p [m], eps_n (1 - n.n_ee): success tolerances;
    max_step: per-joint step clip per iteration [rad]; null_gain: pull toward mid-range in the
    null space [1/iteration], scaled by clip((active joints - 6) / 6, 0, 1); dir_weight: weight
    of the direction rows relative to metres [m]; max_err: the task error's norm is clamped to
    this per iteration (trust region) [m]; keep_p [m], keep_n: at a re-seed check, lanes within
    these errors and inside the limits keep converging instead of restarting.
    """

    damping: float | jax.Array = 2e-3
    eps_p: float | jax.Array = 0.1
    eps_n: float | jax.Array = 0.1
    max_step: float | jax.Array = 1.5
    null_gain: float | jax.Array = 0.1
    dir_weight: float | jax.Array = 0.3
    max_err: float | jax.Array = 0.4
    keep_p: float | jax.Array = 0.2
    keep_n: float | jax.Array = 0.2


@struct.dataclass
class Boxes:
    """Axis-aligned obstacle boxes: lo, hi [..., K, 3] [m]; mask [..., K] bool (False = padding)."""

    lo: jax.Array
    hi: jax.Array
    mask: jax.Array


@struct.dataclass
class IKResult:
    """Best solution per target: q [B,S] [rad], pos_err [B] [m], dir_err [B] (1 - n.n_ee),
    within_limits, collision_free, reached [B] bool (all criteria met)."""

    q: jax.Array
    pos_err: jax.Array
    dir_err: jax.Array
    within_limits: jax.Array
    collision_free: jax.Array
    reached: jax.Array


# ----------------------------------------------------------------------------------------------
# Structure-of-arrays kernel. Vectors are 3-tuples of lane arrays, matrices 3-tuples of columns.


class _SoAChain(NamedTuple):
    rot: tuple  # [S] of 3 columns of 3 scalars (shape () for a shared chain, [B] per target)
    pos: tuple  # [S] of 3 scalars
    mid: tuple  # [S] mid-range [rad]
    lower: tuple
    upper: tuple
    span: tuple  # upper - lower [rad]
    active: tuple  # [S] float 0/1
    tool_rot: tuple  # 3 columns
    tool_pos: tuple
    null_scale: jax.Array  # clip((num_active - 6) / 6, 0, 1): the mid-range pull is for redundancy


class _Targets(NamedTuple):
    p: tuple  # 3 arrays [B] [m]
    n: tuple  # 3 arrays [B], unit


_SLOT_ROWS = 17  # rot (9, column-major), pos (3), lower, upper, mid, span, active
# then the tool: rot (9), pos (3), null_scale


def _pack_chain(chain: Chain) -> jax.Array:
    """Every number the kernel reads from `chain`, as rows of one array [F, *lane] float32
    (F = 17 S + 13; lane () for a shared chain, [B] per target); `_unpack_chain` names them.

    The solver's loops slice this array inside their bodies, so the slices fuse into the DLS
    kernel: slicing the chain into ~260 scalars outside the loops made ~250 one-slice kernels
    (seconds of XLA compile time, and a thunk each per call)."""
    f = jnp.float32
    lo, hi = chain.lower.astype(f), chain.upper.astype(f)
    active = chain.active.astype(f)
    slot = jnp.concatenate(
        [
            jnp.swapaxes(chain.rot.astype(f), -1, -2).reshape(*lo.shape, 9),
            chain.pos.astype(f),
            lo[..., None],
            hi[..., None],
            (0.5 * (lo + hi))[..., None],
            (hi - lo)[..., None],
            active[..., None],
        ],
        axis=-1,
    )  # [..., S, 17]
    null_scale = jnp.clip((jnp.sum(active, axis=-1) - 6.0) / 6.0, 0.0, 1.0)
    tool = jnp.concatenate(
        [
            jnp.swapaxes(chain.tool_rot.astype(f), -1, -2).reshape(*lo.shape[:-1], 9),
            chain.tool_pos.astype(f),
            null_scale[..., None],
        ],
        axis=-1,
    )
    flat = jnp.concatenate([slot.reshape(*lo.shape[:-1], -1), tool], axis=-1)
    return jnp.moveaxis(flat, -1, 0)


def _unpack_chain(P: jax.Array, S: int) -> _SoAChain:
    """The _SoAChain view of `_pack_chain`'s rows (static slices; call it inside a loop body)."""

    def block(b):  # 9 rotation rows, 3 position rows from row b
        rot = tuple(tuple(P[b + 3 * j + i] for i in range(3)) for j in range(3))
        return rot, tuple(P[b + 9 + i] for i in range(3))

    slots = [block(_SLOT_ROWS * k) for k in range(S)]

    def field(i):
        return tuple(P[_SLOT_ROWS * k + i] for k in range(S))

    tool_rot, tool_pos = block(_SLOT_ROWS * S)
    return _SoAChain(
        rot=tuple(r for r, _ in slots),
        pos=tuple(p for _, p in slots),
        lower=field(12),
        upper=field(13),
        mid=field(14),
        span=field(15),
        active=field(16),
        tool_rot=tool_rot,
        tool_pos=tool_pos,
        null_scale=P[_SLOT_ROWS * S + 12],
    )


def _soa_chain(chain: Chain) -> _SoAChain:
    return _unpack_chain(_pack_chain(chain), chain.num_slots)


def _pack_targets(target_pos: jax.Array, target_dir: jax.Array) -> jax.Array:
    """[6, B]: target position rows [m], then unit direction rows."""
    return jnp.concatenate([target_pos.T, target_dir.T], axis=0)


def _unpack_targets(T: jax.Array) -> _Targets:
    return _Targets(tuple(T[i] for i in range(3)), tuple(T[3 + i] for i in range(3)))


def _mv(R, v):
    return tuple(R[0][i] * v[0] + R[1][i] * v[1] + R[2][i] * v[2] for i in range(3))


def _mm(A, B):
    return tuple(_mv(A, col) for col in B)


def _add(a, b):
    return tuple(x + y for x, y in zip(a, b, strict=True))


def _sub(a, b):
    return tuple(x - y for x, y in zip(a, b, strict=True))


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _spin(RJ: tuple, s: jax.Array, co: jax.Array) -> tuple:
    """Columns of RJ Rz(q) from RJ's columns and (sin q, cos q): F_k = J_k Rz(q_k)."""
    x, y, z = RJ
    return (
        tuple(co * a + s * b for a, b in zip(x, y, strict=True)),
        tuple(co * b - s * a for a, b in zip(x, y, strict=True)),
        z,
    )


def _soa_fk(q, c: _SoAChain):
    """Joint axes z_k, joint origins o_k, tool frame columns and tool position, all SoA."""
    axes, origins = [], []
    R = p = None  # F_0 = identity, handled without arithmetic
    for k in range(len(q)):
        if R is None:
            RJ, pJ = c.rot[k], c.pos[k]
        else:
            RJ, pJ = _mm(R, c.rot[k]), _add(p, _mv(R, c.pos[k]))
        R = _spin(RJ, *sincos(q[k]))
        p = pJ
        axes.append(RJ[2])
        origins.append(pJ)
    if R is None:  # zero slots
        return [], [], c.tool_rot, c.tool_pos
    return axes, origins, _mm(R, c.tool_rot), _add(p, _mv(R, c.tool_pos))


def _ldl_solve5(A, b, tiny=1e-12):
    """Solve A y = b for symmetric positive definite 5x5 A (A[i][j], i >= j given) elementwise."""
    n = len(b)
    L = [[None] * n for _ in range(n)]
    D, invD = [None] * n, [None] * n
    for j in range(n):
        d = A[j][j]
        for k in range(j):
            d = d - L[j][k] * L[j][k] * D[k]
        D[j] = jnp.maximum(d, tiny)
        invD[j] = recip(D[j])
        for i in range(j + 1, n):
            v = A[i][j]
            for k in range(j):
                v = v - L[i][k] * L[j][k] * D[k]
            L[i][j] = v * invD[j]
    z = list(b)
    for i in range(n):
        for k in range(i):
            z[i] = z[i] - L[i][k] * z[k]
    y = [z[i] * invD[i] for i in range(n)]
    for i in reversed(range(n)):
        for k in range(i + 1, n):
            y[i] = y[i] - L[k][i] * y[k]
    return y


def dls_step(q: tuple, c: _SoAChain, t: _Targets, prm: IKParams) -> tuple:
    """One DLS iteration on SoA joint arrays q (tuple of S lane arrays) -> new q (same layout)."""
    if len(q) == 0:
        return q
    axes, origins, (tx, ty, tn), p_tool = _soa_fk(q, c)
    wd = prm.dir_weight
    # task error: position, and n_ee x n expressed on the tool's x, y axes
    e = list(_sub(t.p, p_tool))
    pos_err2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
    e += [-_dot(ty, t.n) * wd, _dot(tx, t.n) * wd]
    # clamp the task error's norm to max_err (a trust region for the linearisation)
    e2 = pos_err2 + e[3] * e[3] + e[4] * e[4]
    scale = jnp.minimum(1.0, prm.max_err * rsqrt(jnp.maximum(e2, 1e-12)))
    e = [x * scale for x in e]
    cols, z0 = [], []
    gain = prm.null_gain * c.null_scale
    for k in range(len(q)):
        z = tuple(a * c.active[k] for a in axes[k])
        jv = _cross(z, _sub(p_tool, origins[k]))
        cols.append((*jv, _dot(tx, z) * wd, _dot(ty, z) * wd))
        z0.append(gain * (c.active[k] * (c.mid[k] - q[k])))
    A = [[None] * 5 for _ in range(5)]
    for i in range(5):
        for j in range(i + 1):
            acc = sum(col[i] * col[j] for col in cols)
            A[i][j] = acc + prm.damping if i == j else acc
    # null-space pull: dq = z0 + J^T (J J^T + l^2)^-1 (e - J z0)
    rhs = [e[i] - sum(col[i] * zk for col, zk in zip(cols, z0, strict=True)) for i in range(5)]
    y = _ldl_solve5(A, rhs)
    new_q = []
    for k in range(len(q)):
        dq = z0[k] + sum(cols[k][i] * y[i] for i in range(5))
        dq = jnp.clip(dq, -prm.max_step, prm.max_step)
        new_q.append(wrap_angle(q[k] + dq, c.mid[k]))
    return fused_outputs(*new_q)


def _soa_errors(q: tuple, c: _SoAChain, t: _Targets):
    """Squared position error [m^2], direction error 1 - n.n_ee, within-limits flag (SoA)."""
    _, _, (_, _, tn), p_tool = _soa_fk(q, c)
    ep = _sub(t.p, p_tool)
    pos_err2 = _dot(ep, ep)
    dir_err = 1.0 - _dot(tn, t.n)
    within = jnp.ones(jnp.broadcast_shapes(pos_err2.shape, t.p[0].shape), bool)
    for k in range(len(q)):
        within = within & (q[k] >= c.lower[k]) & (q[k] <= c.upper[k])
    return pos_err2, dir_err, within


def _reseed(
    q: tuple, c: _SoAChain, t: _Targets, prm: IKParams, u0: tuple, rnd: jax.Array, skip: jax.Array
) -> tuple:
    """Restart the lanes that are neither valid nor still converging inside the limits at
    lower + (upper - lower) * frac(u0 + rnd * alpha_k) (a per-lane Kronecker sequence); a no-op
    where `skip` (the last round). Returns (*q, pos_err2, dir_err, within) of the checked q."""
    pos_err2, dir_err, within = _soa_errors(q, c, t)
    conv = (pos_err2 <= prm.eps_p * prm.eps_p) & (dir_err <= prm.eps_n)
    near = (pos_err2 <= prm.keep_p * prm.keep_p) & (dir_err <= prm.keep_n) & within
    keep = (conv & within) | (near & ~conv) | skip
    new_q = []
    for k in range(len(q)):
        u = u0[k] + rnd * _kronecker_alpha(k)
        new_q.append(jnp.where(keep, q[k], _seed(u - jnp.floor(u), c, k)))
    within_f = jnp.where(within, 1.0, 0.0).astype(pos_err2.dtype)
    return fused_outputs(*new_q, pos_err2, dir_err, within_f)


# Kronecker (additive golden-ratio-like) sequence offsets for re-seeding: frac(sqrt(prime)).
_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79)


def _kronecker_alpha(k: int) -> float:
    p = _PRIMES[k % len(_PRIMES)] + 100 * (k // len(_PRIMES))
    return float(np.sqrt(p) % 1.0)


def _seed(u: jax.Array, c: _SoAChain, k: int) -> jax.Array:
    return c.lower[k] + c.span[k] * u


# ----------------------------------------------------------------------------------------------
# Collision checks and the solver's driver (final pick of the best restart per target).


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


def _free_given_centres(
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
    """`_free_given_centres` for one chain at q [S] (the readable kinematics)."""
    centres = kinematics.sphere_centres(chain, q)
    return _free_given_centres(centres, chain.sphere_radius, chain.sphere_slot, boxes, floor)


def _lanes_sphere_centres(chain: Chain, P: jax.Array, q_lanes: jax.Array) -> jax.Array:
    """Collision sphere centres [C, B, P, 3] [m] for joint values q_lanes [C, B, S] of the
    packed chain P (shared, or one per target b). The frames F_0 (identity) .. F_S of all
    lanes come from a scan over the slots (one small kernel per slot step; inactive slots at
    q = 0, as kinematics.frames), then one gather per sphere: the readable vmapped kinematics
    made ~90 kernels of per-slot slices and 3x3 dots, each costing compile time."""
    C, B, S = q_lanes.shape
    lane = P.shape[1:]
    slots = P[: _SLOT_ROWS * S].reshape(S, _SLOT_ROWS, *lane)

    def step(F, xs):
        row, qk = xs
        R = (tuple(F[0:3]), tuple(F[3:6]), tuple(F[6:9]))
        RJ = _mm(R, tuple(tuple(row[3 * j + i] for i in range(3)) for j in range(3)))
        pJ = _add(tuple(F[9:12]), _mv(R, tuple(row[9 + i] for i in range(3))))
        cols = _spin(RJ, *sincos(jnp.where(row[16] > 0, qk, 0.0)))
        F = jnp.stack([jnp.broadcast_to(v, (C, B)) for v in (*cols[0], *cols[1], *cols[2], *pJ)])
        return F, F

    eye = jnp.asarray([1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0], jnp.float32)
    F0 = jnp.broadcast_to(eye[:, None, None], (12, C, B))
    _, Fs = jax.lax.scan(step, F0, (slots, jnp.moveaxis(q_lanes, -1, 0)))
    Fr = jnp.moveaxis(jnp.concatenate([F0[None], Fs]), (0, 1), (2, 3))  # [C, B, S+1, 12]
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


def _as_f32_chain(chain: Chain) -> Chain:
    def conv(x):
        x = jnp.asarray(x)
        return x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(conv, chain)


@functools.partial(jax.jit, static_argnames=("config",))
def solve(
    chain: Chain,
    target_pos: jax.Array,
    target_dir: jax.Array,
    key: jax.Array,
    boxes: Boxes | None = None,
    config: IKConfig = IKConfig(),  # noqa: B008 (frozen, hashable)
    params: IKParams = IKParams(),  # noqa: B008
) -> IKResult:
    """Solve B position + tool-direction targets by batched DLS with restarts (jittable).

    chain: one unbatched Chain shared by all targets, or a Chain with leading axis B.
    target_pos [B,3] [m], target_dir [B,3] (normalised here); key: PRNG key for the starts,
    or one key per target ([B] typed keys or [B,2] raw): then target b gets exactly the starts a
    one-target solve with key b would get, so batching envs does not change their answers.
    boxes: None, shared Boxes [K], or per-target Boxes [B,K]; or a Grid (shared [nx,ny,nz] or
    per-target [B,nx,ny,nz]). Returns the best restart per target.
    """
    chain = _as_f32_chain(chain)
    if isinstance(boxes, Grid):
        boxes = boxes.replace(occupancy=jnp.asarray(boxes.occupancy, bool))
    elif boxes is not None:
        boxes = Boxes(
            jnp.asarray(boxes.lo, jnp.float32),
            jnp.asarray(boxes.hi, jnp.float32),
            jnp.asarray(boxes.mask, bool),
        )
    target_pos = jnp.asarray(target_pos, jnp.float32)
    target_dir = jnp.asarray(target_dir, jnp.float32)
    target_dir = target_dir / jnp.maximum(
        jnp.linalg.norm(target_dir, axis=-1, keepdims=True), 1e-12
    )
    B = target_pos.shape[0]
    S = chain.num_slots
    R = config.restarts
    per_target = chain.lower.ndim == 2
    # the loop bodies unpack P, T and u0 themselves (see _pack_chain)
    P = _pack_chain(chain)
    T = _pack_targets(target_pos, target_dir)

    key = jnp.asarray(key)
    typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
    if key.ndim == (1 if typed else 2):  # per-target keys
        u0 = jax.vmap(lambda k: jax.random.uniform(k, (S, R, 1), jnp.float32))(key)
        u0 = jnp.moveaxis(u0[..., 0], 0, -1)  # [S, R, B]
    else:
        u0 = jax.random.uniform(key, (S, R, B), jnp.float32)
    c, t = _unpack_chain(P, S), _unpack_targets(T)
    if S == 0:  # a fixed tool: only the check
        pe2, dir_err, within = (jnp.broadcast_to(x, (R, B)) for x in _soa_errors((), c, t))
        q_lanes = jnp.zeros((R, B, 0), jnp.float32)
    else:
        # q is carried as one [S, R, B] array: a loop body of a few thunks runs sequentially
        # (XLA:CPU's thunk executor otherwise schedules the 15 per-slot copies of a tuple
        # carry as a task graph, ~10 us per DLS iteration)
        Q = jnp.stack(fused_outputs(*(_seed(u0[k], c, k) for k in range(S))))
        # Rounds of `every` fused DLS steps, each followed by one fused check + re-seed kernel
        # (a no-op in the last round) that also returns the errors of the final q.
        every = config.reseed_every if config.reseed_every > 0 else config.iterations
        rounds = -(-config.iterations // every)  # iterations rounded up to whole rounds

        def dls_body(i, Q):
            q = tuple(Q[k] for k in range(S))
            return jnp.stack(dls_step(q, _unpack_chain(P, S), _unpack_targets(T), params))

        def round_body(rnd, carry):
            Q = jax.lax.fori_loop(0, every, dls_body, carry[0])
            rnd = rnd + 1
            c, t = _unpack_chain(P, S), _unpack_targets(T)
            q = tuple(Q[k] for k in range(S))
            u = tuple(u0[k] for k in range(S))
            out = _reseed(q, c, t, params, u, rnd.astype(jnp.float32), rnd == rounds)
            return (jnp.stack(out[:S]), *out[S:])

        zeros = jnp.zeros((R, B), jnp.float32)
        Q, pe2, dir_err, within = jax.lax.fori_loop(0, rounds, round_body, (Q, zeros, zeros, zeros))
        q_lanes = jnp.moveaxis(Q, 0, -1)  # [R, B, S]
        within = within > 0.5
    pos_err = jnp.sqrt(pe2)
    chain_axis = 0 if per_target else None
    err = jnp.maximum(pos_err / params.eps_p, dir_err / params.eps_n)
    C = config.collision_candidates
    if (boxes is not None or config.floor) and 0 < C < R:
        # candidates: the first C restarts (in restart order, so that float rounding cannot
        # reorder equally good ones) meeting the tolerances inside the limits, then the ones
        # with the smallest error inside the limits, then the rest
        tol_ok = (pos_err <= params.eps_p) & (dir_err <= params.eps_n) & within
        order = jnp.arange(R, dtype=jnp.float32)[:, None]
        rank = jnp.where(tol_ok, order, jnp.where(within, 1e3 + err, 1e9 + err))
        cand = jnp.sort(jnp.argsort(rank, axis=0)[:C], axis=0)  # [C, B], restart order

        def take(x):
            return jnp.take_along_axis(x, cand.reshape(C, B, *([1] * (x.ndim - 2))), axis=0)

        q_lanes, pos_err, dir_err, within, err = (
            take(x) for x in (q_lanes, pos_err, dir_err, within, err)
        )
        R = C
    if boxes is None and not config.floor:
        free = jnp.ones((R, B), bool)
    else:
        if boxes is None:
            box_axis = None
        elif isinstance(boxes, Grid):
            box_axis = None if boxes.occupancy.ndim == 3 else 0
        else:
            box_axis = None if boxes.mask.ndim == 1 else 0

        centres = _lanes_sphere_centres(chain, P, q_lanes)  # [R, B, P, 3]

        def lane_free(ct, rad, slot, bx):
            return _free_given_centres(ct, rad, slot, bx, config.floor)

        f = jax.vmap(lane_free, in_axes=(0, chain_axis, chain_axis, box_axis))  # over targets
        f = jax.vmap(f, in_axes=(0, None, None, None))  # over restarts
        free = f(centres, chain.sphere_radius, chain.sphere_slot, boxes)
    ok = (pos_err <= params.eps_p) & (dir_err <= params.eps_n) & within & free
    score = jnp.where(ok, -1.0, err + jnp.where(within & free, 0.0, 1e6))
    best = jnp.argmin(score, axis=0)  # [B]

    def pick(x):
        return jnp.take_along_axis(x, best[None, :, *([None] * (x.ndim - 2))], axis=0)[0]

    return IKResult(
        q=pick(q_lanes),
        pos_err=pick(pos_err),
        dir_err=pick(dir_err),
        within_limits=pick(within),
        collision_free=pick(free),
        reached=pick(ok),
    )


def stage2_improves(first, second, eps_p, eps_n) -> np.ndarray:
    """Which lanes the second stage's result replaces (host side): those it reached, or where its
    error max(pos_err / eps_p, dir_err / eps_n) is smaller than the first stage's. `first` and
    `second` carry reached, pos_err and dir_err arrays of the same lanes."""

    def err(r):
        return np.maximum(np.asarray(r.pos_err) / eps_p, np.asarray(r.dir_err) / eps_n)

    eps_p, eps_n = np.asarray(eps_p), np.asarray(eps_n)
    return np.asarray(second.reached) | (err(second) < err(first))


def solve_two_stage(
    chain: Chain,
    target_pos: jax.Array,
    target_dir: jax.Array,
    key: jax.Array,
    boxes: Boxes | None = None,
    config: IKConfig = IKConfig(),  # noqa: B008
    params: IKParams = IKParams(),  # noqa: B008
) -> IKResult:
    """`solve`, then re-solve the failed targets with config.stage2_restarts starts (host-side).

    The failures are padded to a power-of-two batch (at least config.stage2_min_batch) so that
    repeated calls reuse a few compiled shapes. Returns numpy-backed arrays.
    """
    k1, k2 = jax.random.split(key)
    res = jax.device_get(solve(chain, target_pos, target_dir, k1, boxes, config, params))
    fail = np.flatnonzero(~np.asarray(res.reached))
    if fail.size == 0:
        return res
    m = max(config.stage2_min_batch, 1 << int(np.ceil(np.log2(fail.size))))
    idx = np.concatenate([fail, np.full(m - fail.size, fail[0])])
    per_target = np.ndim(chain.lower) == 2
    ch2 = tree_take(chain, idx) if per_target else chain
    bx2 = None
    if boxes is not None:
        bx2 = tree_take(boxes, idx) if np.ndim(boxes.mask) == 2 else boxes
    cfg2 = dataclasses.replace(
        config, restarts=config.stage2_restarts, iterations=config.stage2_iterations
    )
    tp, td = np.asarray(target_pos)[idx], np.asarray(target_dir)[idx]
    res2 = jax.device_get(solve(ch2, tp, td, k2, bx2, cfg2, params))
    res2 = tree_take(res2, slice(0, fail.size))

    better = stage2_improves(tree_take(res, fail), res2, params.eps_p, params.eps_n)

    def merge(a, b):
        a = np.array(a)
        a[fail[better]] = np.asarray(b)[better]
        return a

    return jax.tree.map(merge, res, res2)

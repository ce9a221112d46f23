"""The DLS kernel on structure-of-arrays lanes: chain packing, forward kinematics, one DLS step,
task errors and re-seeding.

Inside the solver every scalar of the problem is its own array over the lanes [restarts,
targets] (batch axis last) and the joint slots are unrolled in Python, so that one DLS
iteration compiles to a single XLA fusion (guarded by a test that counts fusions). Per iteration
and lane: forward kinematics, analytic geometric Jacobian, a 5-row task error (3 position rows +
the components of n_ee x n along the tool's x and y axes, so rotation about the tool axis is
free), a pull toward mid-range in the damped null space, and the damped 5x5 normal equations
solved by an elementwise LDL^T. Vectors are 3-tuples of lane arrays, matrices 3-tuples of
columns. The elementwise tricks live in ik/fastmath.py.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax.ik.config import IKParams
from modarm_jax.ik.fastmath import fused_outputs, recip, rsqrt, sincos, wrap_angle
from modarm_jax.kinematics import Chain

__all__ = [
    "SoAChain",
    "SoATargets",
    "pack_chain",
    "soa_chain",
    "as_f32_chain",
    "dls_step",
]


class SoAChain(NamedTuple):
    """A chain as the kernel reads it: per slot, tuples of lane scalars (see pack_chain)."""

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


class SoATargets(NamedTuple):
    """Targets as the kernel reads them: position and unit tool direction, 3 lane arrays each."""

    p: tuple  # 3 arrays [B] [m]
    n: tuple  # 3 arrays [B], unit


SLOT_ROWS = 17  # rot (9, column-major), pos (3), lower, upper, mid, span, active
# then the tool: rot (9), pos (3), null_scale


def pack_chain(chain: Chain) -> jax.Array:
    """Every number the kernel reads from `chain`, as rows of one array [F, *lane] float32
    (F = 17 S + 13; lane () for a shared chain, [B] per target); `unpack_chain` names them.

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


def unpack_chain(P: jax.Array, S: int) -> SoAChain:
    """The SoAChain view of `pack_chain`'s rows (static slices; call it inside a loop body)."""

    def block(b):  # 9 rotation rows, 3 position rows from row b
        rot = tuple(tuple(P[b + 3 * j + i] for i in range(3)) for j in range(3))
        return rot, tuple(P[b + 9 + i] for i in range(3))

    slots = [block(SLOT_ROWS * k) for k in range(S)]

    def field(i):
        return tuple(P[SLOT_ROWS * k + i] for k in range(S))

    tool_rot, tool_pos = block(SLOT_ROWS * S)
    return SoAChain(
        rot=tuple(r for r, _ in slots),
        pos=tuple(p for _, p in slots),
        lower=field(12),
        upper=field(13),
        mid=field(14),
        span=field(15),
        active=field(16),
        tool_rot=tool_rot,
        tool_pos=tool_pos,
        null_scale=P[SLOT_ROWS * S + 12],
    )


def soa_chain(chain: Chain) -> SoAChain:
    """The SoAChain view of `chain` (pack_chain, then unpack_chain)."""
    return unpack_chain(pack_chain(chain), chain.num_slots)


def pack_targets(target_pos: jax.Array, target_dir: jax.Array) -> jax.Array:
    """[6, B]: target position rows [m], then unit direction rows."""
    return jnp.concatenate([target_pos.T, target_dir.T], axis=0)


def unpack_targets(T: jax.Array) -> SoATargets:
    """The SoATargets view of `pack_targets`'s rows."""
    return SoATargets(tuple(T[i] for i in range(3)), tuple(T[3 + i] for i in range(3)))


def mat_vec(R, v):
    """R v for R given as 3 columns."""
    return tuple(R[0][i] * v[0] + R[1][i] * v[1] + R[2][i] * v[2] for i in range(3))


def mat_mat(A, B):
    """A B, both given as 3 columns."""
    return tuple(mat_vec(A, col) for col in B)


def vec_add(a, b):
    """a + b of two 3-tuples."""
    return tuple(x + y for x, y in zip(a, b, strict=True))


def _sub(a, b):
    return tuple(x - y for x, y in zip(a, b, strict=True))


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def spin(RJ: tuple, s: jax.Array, co: jax.Array) -> tuple:
    """Columns of RJ Rz(q) from RJ's columns and (sin q, cos q): F_k = J_k Rz(q_k)."""
    x, y, z = RJ
    return (
        tuple(co * a + s * b for a, b in zip(x, y, strict=True)),
        tuple(co * b - s * a for a, b in zip(x, y, strict=True)),
        z,
    )


def soa_fk(q, c: SoAChain):
    """Joint axes z_k, joint origins o_k, tool frame columns and tool position, all SoA."""
    axes, origins = [], []
    R = p = None  # F_0 = identity, handled without arithmetic
    for k in range(len(q)):
        if R is None:
            RJ, pJ = c.rot[k], c.pos[k]
        else:
            RJ, pJ = mat_mat(R, c.rot[k]), vec_add(p, mat_vec(R, c.pos[k]))
        R = spin(RJ, *sincos(q[k]))
        p = pJ
        axes.append(RJ[2])
        origins.append(pJ)
    if R is None:  # zero slots
        return [], [], c.tool_rot, c.tool_pos
    return axes, origins, mat_mat(R, c.tool_rot), vec_add(p, mat_vec(R, c.tool_pos))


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


def dls_step(q: tuple, c: SoAChain, t: SoATargets, prm: IKParams) -> tuple:
    """One DLS iteration on SoA joint arrays q (tuple of S lane arrays) -> new q (same layout)."""
    if len(q) == 0:
        return q
    axes, origins, (tx, ty, tn), p_tool = soa_fk(q, c)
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


def soa_errors(q: tuple, c: SoAChain, t: SoATargets):
    """Squared position error [m^2], direction error 1 - n.n_ee, within-limits flag (SoA)."""
    _, _, (_, _, tn), p_tool = soa_fk(q, c)
    ep = _sub(t.p, p_tool)
    pos_err2 = _dot(ep, ep)
    dir_err = 1.0 - _dot(tn, t.n)
    within = jnp.ones(jnp.broadcast_shapes(pos_err2.shape, t.p[0].shape), bool)
    for k in range(len(q)):
        within = within & (q[k] >= c.lower[k]) & (q[k] <= c.upper[k])
    return pos_err2, dir_err, within


def reseed(
    q: tuple, c: SoAChain, t: SoATargets, prm: IKParams, u0: tuple, rnd: jax.Array, skip: jax.Array
) -> tuple:
    """Restart the lanes that are neither valid nor still converging inside the limits at
    lower + (upper - lower) * frac(u0 + rnd * alpha_k) (a per-lane Kronecker sequence); a no-op
    where `skip` (the last round). Returns (*q, pos_err2, dir_err, within) of the checked q."""
    pos_err2, dir_err, within = soa_errors(q, c, t)
    conv = (pos_err2 <= prm.eps_p * prm.eps_p) & (dir_err <= prm.eps_n)
    near = (pos_err2 <= prm.keep_p * prm.keep_p) & (dir_err <= prm.keep_n) & within
    keep = (conv & within) | (near & ~conv) | skip
    new_q = [jnp.where(keep, q[k], _restart(u0[k], rnd, c, k)) for k in range(len(q))]
    within_f = jnp.where(within, 1.0, 0.0).astype(pos_err2.dtype)
    return fused_outputs(*new_q, pos_err2, dir_err, within_f)


def reseed_where(q: tuple, c: SoAChain, u0: tuple, rnd: jax.Array, mask: jax.Array) -> tuple:
    """q with the lanes `mask` restarted at lower + (upper - lower) * frac(u0 + rnd * alpha_k)
    (the per-lane Kronecker sequence of `reseed`, at a fractional `rnd` for offsets of its own)."""
    return fused_outputs(
        *(jnp.where(mask, _restart(u0[k], rnd, c, k), q[k]) for k in range(len(q)))
    )


def _restart(u0: jax.Array, rnd: jax.Array, c: SoAChain, k: int) -> jax.Array:
    """Joint k's restart at re-seed round rnd: its range at frac(u0 + rnd * alpha_k) [rad]."""
    u = u0 + rnd * _kronecker_alpha(k)
    return seed(u - jnp.floor(u), c, k)


# Kronecker (additive golden-ratio-like) sequence offsets for re-seeding: frac(sqrt(prime)).
_PRIMES = (2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53, 59, 61, 67, 71, 73, 79)


def _kronecker_alpha(k: int) -> float:
    p = _PRIMES[k % len(_PRIMES)] + 100 * (k // len(_PRIMES))
    return float(np.sqrt(p) % 1.0)


def seed(u: jax.Array, c: SoAChain, k: int) -> jax.Array:
    """Start of joint k at the fraction u in [0, 1) of its range [rad]."""
    return c.lower[k] + c.span[k] * u


def as_f32_chain(chain: Chain) -> Chain:
    """`chain` with every floating leaf as a float32 array (integer and bool leaves kept)."""

    def conv(x):
        x = jnp.asarray(x)
        return x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x

    return jax.tree.map(conv, chain)

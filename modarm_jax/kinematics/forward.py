"""Readable single-design kinematics of a padded Chain (vmap at the call site).

Frames follow the Chain convention (kinematics.chain): J_k = F_{k-1} X_k, F_k = J_k Rz(q_k),
tool = F_S (tool_rot, tool_pos). These are the reference implementations; the IK solver's fast
kernels (modarm_jax.ik: the DLS step, the sphere centres of all lanes) are tested against them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from modarm_jax.kinematics.chain import Chain

__all__ = ["fk", "frames", "jacobian", "sphere_centres", "rot_z"]


def rot_z(q: jax.Array) -> jax.Array:
    """Rotation matrix [3,3] about z by q [rad]."""
    c, s = jnp.cos(q), jnp.sin(q)
    z, o = jnp.zeros_like(q), jnp.ones_like(q)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def _walk(chain: Chain, q: jax.Array):
    """Joint frames (R_J [S,3,3], o_J [S,3]) and frames F_0..F_S (R [S+1,3,3], p [S+1,3])."""
    q = jnp.where(chain.active, q, 0.0)
    R = jnp.eye(3, dtype=jnp.asarray(chain.rot).dtype)
    p = jnp.zeros(3, dtype=jnp.asarray(chain.pos).dtype)
    Rs, ps, RJs, oJs = [R], [p], [], []
    for k in range(chain.num_slots):  # S is small and static: unrolled
        RJ = R @ chain.rot[k]
        oJ = p + R @ chain.pos[k]
        R, p = RJ @ rot_z(q[k]), oJ
        Rs.append(R)
        ps.append(p)
        RJs.append(RJ)
        oJs.append(oJ)
    return jnp.stack(RJs), jnp.stack(oJs), jnp.stack(Rs), jnp.stack(ps)


def frames(chain: Chain, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Frames F_0..F_S in world coordinates: (R [S+1,3,3], p [S+1,3] [m]) for q [S] [rad]."""
    _, _, R, p = _walk(chain, q)
    return R, p


def fk(chain: Chain, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Tool pose in world coordinates: (p_world_tool [3] [m], R_world_tool [3,3]) for q [S]."""
    R, p = frames(chain, q)
    return p[-1] + R[-1] @ chain.tool_pos, R[-1] @ chain.tool_rot


def jacobian(chain: Chain, q: jax.Array) -> jax.Array:
    """Geometric Jacobian J [6,S] of the tool frame in world coordinates.

    Rows 0..2: linear velocity of the tool origin [m/rad], rows 3..5: angular velocity; column k
    is (z_k x (p_tool - o_k), z_k) for joint axis z_k through o_k, zero for inactive slots.
    """
    RJ, oJ, R, p = _walk(chain, q)
    p_tool = p[-1] + R[-1] @ chain.tool_pos
    z = RJ[:, :, 2] * chain.active[:, None]
    jv = jnp.cross(z, p_tool[None, :] - oJ)
    return jnp.concatenate([jv, z], axis=1).T


def sphere_centres(chain: Chain, q: jax.Array) -> jax.Array:
    """World positions [P,3] [m] of the collision spheres (each rigid in frame F_sphere_slot)."""
    R, p = frames(chain, q)
    Rk = R[chain.sphere_slot]
    return jnp.einsum("pij,pj->pi", Rk, chain.sphere_pos) + p[chain.sphere_slot]

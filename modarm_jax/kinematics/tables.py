"""Designs as module-index arrays: per-module tables and a jittable chain assembly.

`module_tables(library)` (host) turns every module into fixed-shape arrays: up to J joints
(J = library.max_joints_per_module) with the fixed transform before each (joint axes normalised
to z), the transform after the last joint to the output/tool frame, and covering spheres per
segment. `assemble_chain(tables, modules)` (jittable, vmappable) builds the padded Chain of a
design given as Nmax module indices (-1 = empty): module i owns slots i*J .. i*J+J-1, so the
chain has Nmax*J slots and a batch of designs is one array batch. It equals the compiler's
template chain (`compiler.compile_chain`, tested), without any host work per design.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import struct
from modarm_jax.host import to_device
from modarm_jax.kinematics.chain import Chain, axis_to_z_rotation
from modarm_jax.kinematics.geometry import covering_spheres, mjcf_size
from modarm_jax.library import Library
from modarm_jax.objective import NMAX

__all__ = [
    "ModuleTables",
    "module_tables",
    "assemble_chain",
    "design_indices",
    "compact_chain",
    "pack_spheres",
]


@struct.dataclass
class ModuleTables:
    """Per-module arrays (M modules, J joints per module, P spheres per module).

    X_rot [M,J,3,3], X_pos [M,J,3]: previous frame (input frame for j = 0) -> joint frame j.
    active [M,J] bool, lower/upper [M,J] [rad]. out_rot [M,3,3], out_pos [M,3]: frame after the
    last joint slot -> output (or tool) frame. sphere_pos [M,P,3] [m] in the frame of segment
    sphere_seg [M,P] (0 = input frame, s = after joint s), sphere_radius [M,P] [m] (0 = pad).
    mass [M] [kg], num_joints [M], is_base [M], is_end_effector [M].
    effort [M,J] [N m] (inf: none given); seg_mass [M,J+1] [kg] and seg_moment [M,J+1,3]
    [kg m]: each segment's mass and first moment in its (normalised) frame.
    """

    X_rot: jax.Array
    X_pos: jax.Array
    active: jax.Array
    lower: jax.Array
    upper: jax.Array
    out_rot: jax.Array
    out_pos: jax.Array
    sphere_pos: jax.Array
    sphere_seg: jax.Array
    sphere_radius: jax.Array
    mass: jax.Array
    num_joints: jax.Array
    is_base: jax.Array
    is_end_effector: jax.Array
    effort: jax.Array
    seg_mass: jax.Array
    seg_moment: jax.Array
    joints_per_module: int = struct.field(pytree_node=False, default=1)

    @property
    def num_modules(self) -> int:
        return int(self.mass.shape[0])


def module_tables(library: Library, dtype=np.float32) -> ModuleTables:
    """Host-side tables of every module in library order."""
    mods = library.modules
    M, J = len(mods), library.max_joints_per_module
    X_rot = np.tile(np.eye(3), (M, J, 1, 1))
    X_pos = np.zeros((M, J, 3))
    active = np.zeros((M, J), bool)
    lower = np.zeros((M, J))
    upper = np.zeros((M, J))
    out_rot = np.tile(np.eye(3), (M, 1, 1))
    out_pos = np.zeros((M, 3))
    effort = np.full((M, J), np.inf)
    seg_mass = np.zeros((M, J + 1))
    seg_moment = np.zeros((M, J + 1, 3))
    spheres: list[list[tuple[int, np.ndarray, float]]] = []
    for i, m in enumerate(mods):
        align = [np.eye(3)]  # rotation original segment frame -> normalised frame
        for j, pj in enumerate(m.joints):
            R_a = axis_to_z_rotation(pj.axis)
            T = pj.T_seg_joint
            X_rot[i, j] = align[-1].T @ T[:3, :3] @ R_a
            X_pos[i, j] = align[-1].T @ T[:3, 3]
            active[i, j] = True
            lower[i, j], upper[i, j], effort[i, j] = pj.lower, pj.upper, pj.effort
            align.append(R_a)
        out_rot[i] = align[-1].T @ m.T_seg_out[:3, :3]
        out_pos[i] = align[-1].T @ m.T_seg_out[:3, 3]
        sph = []
        for lk in m.links:
            com = lk.T_seg_link[:3, :3] @ lk.com + lk.T_seg_link[:3, 3]
            seg_mass[i, lk.segment] += lk.mass
            seg_moment[i, lk.segment] += lk.mass * (align[lk.segment].T @ com)
            for g in lk.geoms:
                Rg, pg = g.T_seg_geom[:3, :3], g.T_seg_geom[:3, 3]
                for c, r in covering_spheres(g.kind, mjcf_size(g.kind, g.size)):
                    sph.append((lk.segment, align[lk.segment].T @ (Rg @ c + pg), r))
        spheres.append(sph)
    P = max(1, max(len(s) for s in spheres))
    sphere_pos = np.zeros((M, P, 3))
    sphere_seg = np.zeros((M, P), np.int32)
    sphere_radius = np.zeros((M, P))
    for i, sph in enumerate(spheres):
        for k, (seg, c, r) in enumerate(sph):
            sphere_pos[i, k], sphere_seg[i, k], sphere_radius[i, k] = c, seg, r
    f = dtype
    return ModuleTables(
        X_rot=to_device(X_rot, f),
        X_pos=to_device(X_pos, f),
        active=to_device(active),
        lower=to_device(lower, f),
        upper=to_device(upper, f),
        out_rot=to_device(out_rot, f),
        out_pos=to_device(out_pos, f),
        sphere_pos=to_device(sphere_pos, f),
        sphere_seg=to_device(sphere_seg),
        sphere_radius=to_device(sphere_radius, f),
        mass=to_device([m.mass for m in mods], f),
        num_joints=to_device([m.num_joints for m in mods], jnp.int32),
        is_base=to_device([m.kind == "base" for m in mods]),
        is_end_effector=to_device([m.end_effector for m in mods]),
        effort=to_device(effort, f),
        seg_mass=to_device(seg_mass, f),
        seg_moment=to_device(seg_moment, f),
        joints_per_module=J,
    )


def design_indices(library: Library, names, nmax: int = NMAX) -> np.ndarray:
    """Module names -> int32 [nmax] library indices padded with -1."""
    idx = np.full(nmax, -1, np.int32)
    design = library.design(names, complete=False)
    idx[: len(design)] = [library.index(n) for n in design.names]
    return idx


def assemble_chain(tables: ModuleTables, modules: jax.Array) -> Chain:
    """Padded Chain of one design given as module indices [Nmax] (-1 = empty); jittable.

    Two routes lead from a design to its chain, kept for speed and tested to agree: this one
    (device-side, no host work per design) scores batches of designs in the search, training and
    sweeps; `compiler.compile_chain` (template MJCF read by MuJoCo) serves `reach.evaluate` (the
    final check of found designs), the workspace maps and the exports.

    Slot layout: module i owns slots i*J .. i*J+J-1. The first joint slot of module i starts
    from the previous module's output frame, so X = out_{i-1} @ X_{i,0}."""
    N = modules.shape[0]
    J = tables.joints_per_module
    valid = modules >= 0
    idx = jnp.maximum(modules, 0)
    f = tables.X_rot.dtype
    eye = jnp.eye(3, dtype=f)
    X_rot = jnp.where(valid[:, None, None, None], tables.X_rot[idx], eye)  # [N,J,3,3]
    X_pos = jnp.where(valid[:, None, None], tables.X_pos[idx], 0.0)  # [N,J,3]
    active = valid[:, None] & tables.active[idx]
    lower = jnp.where(active, tables.lower[idx], 0.0)
    upper = jnp.where(active, tables.upper[idx], 0.0)
    out_rot = jnp.where(valid[:, None, None], tables.out_rot[idx], eye)  # [N,3,3]
    out_pos = jnp.where(valid[:, None], tables.out_pos[idx], 0.0)
    prev_rot = jnp.concatenate([eye[None], out_rot[:-1]])  # output frame of module i-1
    prev_pos = jnp.concatenate([jnp.zeros((1, 3), f), out_pos[:-1]])
    X_rot = X_rot.at[:, 0].set(prev_rot @ X_rot[:, 0])
    X_pos = X_pos.at[:, 0].set(prev_pos + jnp.einsum("nij,nj->ni", prev_rot, X_pos[:, 0]))
    # spheres: segment 0 lives in the module's input frame = frame i*J composed with prev_out
    seg = tables.sphere_seg[idx]  # [N,P]
    c = tables.sphere_pos[idx]  # [N,P,3]
    c0 = jnp.einsum("nij,npj->npi", prev_rot, c) + prev_pos[:, None, :]
    c = jnp.where((seg == 0)[..., None], c0, c)
    frame = jnp.arange(N, dtype=jnp.int32)[:, None] * J + seg
    radius = jnp.where(valid[:, None], tables.sphere_radius[idx], 0.0)
    n_j = jnp.sum(active).astype(jnp.int32)
    mass = jnp.sum(jnp.where(valid, tables.mass[idx], 0.0))
    # segment masses: segment 0 (the input frame) composed with prev_out, as the spheres
    m_seg = jnp.where(valid[:, None], tables.seg_mass[idx], 0.0)  # [N,J+1]
    moment = tables.seg_moment[idx]  # [N,J+1,3]
    moment0 = jnp.einsum("nij,nj->ni", prev_rot, moment[:, 0]) + m_seg[:, :1] * prev_pos
    moment = jnp.where(valid[:, None, None], moment.at[:, 0].set(moment0), 0.0)
    seg_frame = (jnp.arange(N, dtype=jnp.int32)[:, None] * J + jnp.arange(J + 1)).reshape(-1)
    slot_mass = jax.ops.segment_sum(m_seg.reshape(-1), seg_frame, N * J + 1)
    slot_moment = jax.ops.segment_sum(moment.reshape(-1, 3), seg_frame, N * J + 1)
    return Chain(
        rot=X_rot.reshape(N * J, 3, 3),
        pos=X_pos.reshape(N * J, 3),
        lower=lower.reshape(N * J),
        upper=upper.reshape(N * J),
        active=active.reshape(N * J),
        tool_rot=out_rot[-1],
        tool_pos=out_pos[-1],
        sphere_pos=c.reshape(-1, 3),
        sphere_radius=radius.reshape(-1),
        sphere_slot=frame.reshape(-1),
        mass=mass,
        num_joints=n_j,
        effort=jnp.where(active, tables.effort[idx], jnp.inf).reshape(N * J),
        slot_mass=slot_mass.at[0].set(0.0),  # the base's links stand on the world
        slot_moment=slot_moment.at[0].set(0.0),
        sphere_module=jnp.broadcast_to(jnp.arange(N, dtype=jnp.int32)[:, None], seg.shape).reshape(
            -1
        ),
    )


def _zero_angle_frames(chain: Chain) -> tuple[jax.Array, jax.Array]:
    """The frames F_0..F_S of a chain at q = 0: rotations [S+1,3,3], origins [S+1,3] [m] (a scan:
    a short program for any slot count)."""

    def step(frame, X):
        R, p = frame
        new = (R @ X[0], p + R @ X[1])
        return new, new

    first = (jnp.eye(3, dtype=chain.rot.dtype), jnp.zeros(3, chain.pos.dtype))
    _, (R, p) = jax.lax.scan(step, first, (chain.rot, chain.pos))
    return jnp.concatenate([first[0][None], R]), jnp.concatenate([first[1][None], p])


def compact_chain(chain: Chain, num_slots: int) -> Chain:
    """The same arm on num_slots joint slots: its actuated joints moved to the front, the fixed
    transforms of the passive slots between them folded in (jittable; one unbatched chain).

    With A_k the frames at q = 0 and a_1 < a_2 < ... the active slots, slot i gets the fixed
    transform A_{a_(i-1)}^-1 A_(a_i) (exact: the slots between are identities at any q), the tool
    and each sphere the transform from the last active slot before them. A chain with more
    joints than num_slots keeps only the first num_slots (callers must not use it: reach_batch
    reports such designs unreached)."""
    S0, S = chain.num_slots, num_slots
    A_R, A_p = _zero_angle_frames(chain)
    k = jnp.arange(1, S0 + 1)
    count = jnp.cumsum(chain.active.astype(jnp.int32))  # active slots up to slot k
    i = jnp.arange(1, S + 1)
    onehot = chain.active[None, :] & (count[None, :] == i[:, None])  # [S, S0]
    a = jnp.sum(jnp.where(onehot, k[None, :], 0), axis=1)  # active slot of compact slot i, or 0
    valid = a > 0
    a_prev = jnp.concatenate([jnp.zeros(1, a.dtype), a[:-1]])

    def relative(base, k_, R_local, p_local):
        """Transform from frame A_base to A_k_ applied to a local (R, p) in frame k_."""
        Rb = A_R[base]
        return Rb.T @ A_R[k_] @ R_local, Rb.T @ (A_p[k_] + A_R[k_] @ p_local - A_p[base])

    eye, zero = jnp.eye(3, dtype=chain.rot.dtype), jnp.zeros(3, chain.pos.dtype)
    rot, pos = jax.vmap(lambda b, c: relative(b, c, eye, zero))(a_prev, a)
    rot = jnp.where(valid[:, None, None], rot, eye)
    pos = jnp.where(valid[:, None], pos, 0.0)
    last = jnp.max(jnp.where(chain.active, k, 0))  # last active slot (0: none)
    tool_rot, tool_pos = relative(last, S0, chain.tool_rot, chain.tool_pos)
    before = jnp.concatenate([jnp.zeros(1, k.dtype), jax.lax.cummax(jnp.where(chain.active, k, 0))])
    n_before = jnp.concatenate([jnp.zeros(1, count.dtype), count])
    f = chain.sphere_slot
    _, sphere_pos = jax.vmap(lambda b, c, x: relative(b, c, eye, x))(before[f], f, chain.sphere_pos)
    take = jnp.maximum(a - 1, 0)
    # each slot's mass moves to the last active slot at or before it (moment: R s + m p)
    k0 = jnp.arange(S0 + 1)
    R_rel, p_rel = jax.vmap(lambda b, c: relative(b, c, eye, zero))(before, k0)
    moment = jnp.einsum("kij,kj->ki", R_rel, chain.slot_moment) + chain.slot_mass[:, None] * p_rel
    into = jnp.minimum(n_before, S)
    return chain.replace(
        rot=rot,
        pos=pos,
        lower=jnp.where(valid, chain.lower[take], 0.0),
        upper=jnp.where(valid, chain.upper[take], 0.0),
        active=valid,
        tool_rot=tool_rot,
        tool_pos=tool_pos,
        sphere_pos=sphere_pos,
        sphere_slot=jnp.minimum(n_before[f], S).astype(chain.sphere_slot.dtype),
        effort=jnp.where(valid, chain.effort[take], jnp.inf),
        slot_mass=jax.ops.segment_sum(chain.slot_mass, into, S + 1),
        slot_moment=jax.ops.segment_sum(moment, into, S + 1),
    )


def pack_spheres(chain: Chain, num_spheres: int) -> tuple[Chain, jax.Array]:
    """One chain with its spheres in use (radius > 0) moved to the front, in order, and the
    sphere arrays cut to num_spheres; and whether all of them fit (jittable)."""
    used = chain.sphere_radius > 0
    order = jnp.argsort(~used, stable=True)[:num_spheres]
    packed = chain.replace(
        sphere_pos=chain.sphere_pos[order],
        sphere_radius=chain.sphere_radius[order],
        sphere_slot=chain.sphere_slot[order],
        sphere_module=chain.sphere_module[order],
    )
    return packed, jnp.sum(used) <= num_spheres

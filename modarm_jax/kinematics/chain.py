"""Padded kinematic chains: a design as fixed-shape arrays of joint slots, so designs batch.

Frames: F_0 is the world (base) frame. Slot k (1-based in the maths, index k-1 in arrays) has a
fixed transform X_k = (rot[k], pos[k]) from F_{k-1} to its joint frame J_k, whose z-axis is the
joint axis; F_k = J_k @ Rz(q_k). The tool frame is T_world_tool = F_S @ (tool_rot, tool_pos).
Passive modules fold into the fixed transforms, so only actuated joints cost a slot. Empty slots
keep rot = I, pos = 0, lower = upper = 0 and active = False, so with q = 0 they are exact
identities and their Jacobian columns are masked.

Collision geometry is a padded set of covering spheres, each rigidly attached to one frame F_k
(sphere_slot = k, 0..S), with radius 0 for padding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import struct
from modarm_jax.kinematics.geometry import homogeneous
from modarm_jax.objective import NMAX

__all__ = [
    "reference_6dof",
    "NUM_SPHERES",
    "SPHERE_BUCKETS",
    "NUM_SLOTS",
    "SMALL_SLOTS",
    "Chain",
    "ChainSpec",
    "Joint",
    "stack_chains",
    "trim_spheres",
    "chain_from_spec",
    "serial_chain",
    "axis_to_z_rotation",
]

NUM_SLOTS = NMAX  # default number of joint slots
SMALL_SLOTS = 8  # slot bucket for designs with few joints (less work per iteration, faster compile)
NUM_SPHERES = 384  # default padded number of collision spheres per design
# sphere counts the solver's programs are compiled for (trim_spheres): up to 128 holds two thirds
# of random 15-module designs of the bundled library, 256 all of them; a collision check of 384
# padded spheres made evaluate 1.5-2.7x slower than one of 128
SPHERE_BUCKETS = (128, 256, NUM_SPHERES)


@struct.dataclass
class Chain:
    """A padded serial chain (leading batch axes allowed on every field).

    rot [..., S, 3, 3], pos [..., S, 3] [m]: fixed transform F_{k-1} -> J_k.
    lower, upper [..., S] [rad]: joint limits; active [..., S] bool: slot holds a joint.
    tool_rot [..., 3, 3], tool_pos [..., 3] [m]: F_S -> tool frame.
    sphere_pos [..., P, 3] [m] in frame F_{sphere_slot}; sphere_radius [..., P] [m] (0 = pad);
    sphere_slot [..., P] int32 in 0..S; sphere_module [..., P] int32: the module (position in
    the design) whose geometry the sphere covers (the self-collision check's pair rule).
    mass [...] [kg]; num_joints [...] int32.
    effort [..., S] [N m]: torque limit of each joint (inf: none given, or no joint).
    slot_mass [..., S+1] [kg], slot_moment [..., S+1, 3] [kg m]: the mass rigidly attached to
    frame F_k and its first moment (mass x centre of mass) in F_k (the static torque check).
    sphere_pairs [K, 2] int32 or None: the sphere pairs the self-collision check tests, for one
    shared chain (kinematics.with_self_pairs; (0, 0) pads); None: every pair of the arrays.
    """

    rot: jax.Array
    pos: jax.Array
    lower: jax.Array
    upper: jax.Array
    active: jax.Array
    tool_rot: jax.Array
    tool_pos: jax.Array
    sphere_pos: jax.Array
    sphere_radius: jax.Array
    sphere_slot: jax.Array
    mass: jax.Array
    num_joints: jax.Array
    sphere_module: jax.Array
    effort: jax.Array
    slot_mass: jax.Array
    slot_moment: jax.Array
    sphere_pairs: jax.Array | None = None

    @property
    def num_slots(self) -> int:
        return int(self.lower.shape[-1])


@dataclass
class Joint:
    """One actuated revolute joint of a host-side chain spec (float64)."""

    T_prev_joint: np.ndarray  # 4x4 from the previous frame to the joint frame (any axis)
    axis: np.ndarray  # unit axis in the joint frame
    lower: float  # [rad]
    upper: float  # [rad]
    name: str = ""


@dataclass
class ChainSpec:
    """Host-side (numpy float64) description of a serial chain before padding.

    joints[k].T_prev_joint is relative to the frame after joint k-1 (world for k = 0);
    T_last_tool is relative to the frame after the last joint (world if there is none).
    spheres: list of (frame index 0..n_joints, centre [3] in that frame, radius).
    """

    joints: list[Joint]
    T_last_tool: np.ndarray
    spheres: list[tuple[int, np.ndarray, float]] = field(default_factory=list)
    mass: float = 0.0


def axis_to_z_rotation(axis: np.ndarray) -> np.ndarray:
    """Rotation R (3x3) with R @ e_z = axis (unit); so Rot(axis, q) = R Rz(q) R^T."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, a))
    if c > 1.0 - 1e-12:
        return np.eye(3)
    if c < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])  # rotation by pi about x
    v = np.cross(z, a)
    s = np.linalg.norm(v)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def chain_from_spec(
    spec: ChainSpec, num_slots: int = NUM_SLOTS, num_spheres: int = NUM_SPHERES
) -> Chain:
    """Normalise every joint axis to its frame's z-axis and pad to `num_slots` slots (numpy)."""
    n = len(spec.joints)
    if n > num_slots:
        raise ValueError(f"chain has {n} joints, more than num_slots={num_slots}")
    if len(spec.spheres) > num_spheres:
        raise ValueError(f"chain has {len(spec.spheres)} spheres, more than {num_spheres}")
    rot = np.tile(np.eye(3), (num_slots, 1, 1))
    pos = np.zeros((num_slots, 3))
    lower = np.zeros(num_slots)
    upper = np.zeros(num_slots)
    active = np.zeros(num_slots, dtype=bool)
    # align[k]: rotation from the original joint-k frame to the normalised one (R_a).
    align = [np.eye(3)]
    for k, j in enumerate(spec.joints):
        R_a = axis_to_z_rotation(j.axis)
        # F_prev(normalised) = F_prev(orig) @ R_prev  =>  X = R_prev^T @ T_prev_joint @ R_a
        T = homogeneous(align[-1].T, np.zeros(3)) @ j.T_prev_joint @ homogeneous(R_a, np.zeros(3))
        rot[k], pos[k] = T[:3, :3], T[:3, 3]
        lower[k], upper[k], active[k] = j.lower, j.upper, True
        align.append(R_a)
    T_tool = homogeneous(align[-1].T, np.zeros(3)) @ spec.T_last_tool
    sphere_pos = np.zeros((num_spheres, 3))
    sphere_radius = np.zeros(num_spheres)
    sphere_slot = np.zeros(num_spheres, dtype=np.int32)
    for i, (frame, centre, radius) in enumerate(spec.spheres):
        sphere_pos[i] = align[frame].T @ np.asarray(centre, dtype=np.float64)
        sphere_radius[i] = radius
        sphere_slot[i] = frame
    return Chain(
        rot=rot,
        pos=pos,
        lower=lower,
        upper=upper,
        active=active,
        tool_rot=T_tool[:3, :3],
        tool_pos=T_tool[:3, 3],
        sphere_pos=sphere_pos,
        sphere_radius=sphere_radius,
        sphere_slot=sphere_slot,
        mass=np.float64(spec.mass),
        num_joints=np.int32(n),
        sphere_module=sphere_slot.copy(),  # no modules: each frame's spheres are one part
        effort=np.full(num_slots, np.inf),
        slot_mass=np.zeros(num_slots + 1),
        slot_moment=np.zeros((num_slots + 1, 3)),
    )


def trim_spheres(chains: Sequence[Chain]) -> list[Chain]:
    """Cut the padded sphere arrays of host chains to the first of SPHERE_BUCKETS that holds the
    largest used count (fewer padded spheres: cheaper collision checks; few distinct shapes).
    Spheres must be packed at the front, as `chain_from_spec` and the compiler write them."""
    used = max(int(np.count_nonzero(np.asarray(c.sphere_radius) > 0)) for c in chains)
    have = min(int(np.shape(c.sphere_radius)[-1]) for c in chains)
    P = min(have, next((b for b in SPHERE_BUCKETS if b >= used), have))
    return [
        c.replace(
            sphere_pos=np.asarray(c.sphere_pos)[..., :P, :],
            sphere_radius=np.asarray(c.sphere_radius)[..., :P],
            sphere_slot=np.asarray(c.sphere_slot)[..., :P],
            sphere_module=np.asarray(c.sphere_module)[..., :P],
        )
        for c in chains
    ]


def stack_chains(chains: Sequence[Chain], dtype=jnp.float32) -> Chain:
    """Stack host chains along a new leading axis and move them to JAX arrays."""

    def stack(*xs):
        arr = np.stack([np.asarray(x) for x in xs])
        if arr.dtype.kind == "f":
            return jnp.asarray(arr, dtype=dtype)
        return jnp.asarray(arr)

    return jax.tree.map(stack, *chains)


def serial_chain(
    axes: Sequence[Sequence[float]],
    offsets: Sequence[Sequence[float]],
    limits: Sequence[tuple[float, float]],
    tool_offset: Sequence[float] = (0.0, 0.0, 0.0),
    num_slots: int = NUM_SLOTS,
    num_spheres: int = NUM_SPHERES,
) -> Chain:
    """A simple serial chain for tests and benchmarks: joint k sits at `offsets[k]` (in the frame
    after joint k-1, no rotation) and turns about `axes[k]`; the tool is `tool_offset` beyond the
    last joint with the same orientation."""
    joints = [
        Joint(homogeneous(np.eye(3), np.asarray(o, float)), np.asarray(a, float), lo, hi)
        for a, o, (lo, hi) in zip(axes, offsets, limits, strict=True)
    ]
    spec = ChainSpec(
        joints=joints, T_last_tool=homogeneous(np.eye(3), np.asarray(tool_offset, float))
    )
    return chain_from_spec(spec, num_slots=num_slots, num_spheres=num_spheres)


def reference_6dof(num_slots: int = NUM_SLOTS) -> Chain:
    """A 6-DOF test arm: joint axes z, y, y, z, y, z at offsets 0, 0.3, 0.4, 0.35, 0.1, 0.1 m
    along z (each in the frame after the previous joint), limits +/-160, +/-145, +/-120 deg
    (repeated for joints 4-6), tool 0.08 m along z beyond the last joint; padded to num_slots."""
    d = np.deg2rad
    return serial_chain(
        axes=[(0, 0, 1), (0, 1, 0), (0, 1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1)],
        offsets=[(0, 0, 0), (0, 0, 0.3), (0, 0, 0.4), (0, 0, 0.35), (0, 0, 0.1), (0, 0, 0.1)],
        limits=[(-d(160), d(160)), (-d(145), d(145)), (-d(120), d(120))] * 2,
        tool_offset=(0, 0, 0.08),
        num_slots=num_slots,
    )

"""Kinematic chains: padded joint-slot arrays, forward kinematics, per-module tables."""

from modarm_jax.kinematics.chain import (
    NUM_SLOTS,
    NUM_SPHERES,
    SMALL_SLOTS,
    SPHERE_BUCKETS,
    Chain,
    ChainSpec,
    Joint,
    axis_to_z_rotation,
    chain_from_spec,
    reference_6dof,
    serial_chain,
    stack_chains,
    trim_spheres,
)
from modarm_jax.kinematics.forward import fk, frames, jacobian, rot_z, sphere_centres
from modarm_jax.kinematics.geometry import (
    covering_spheres,
    homogeneous,
    mjcf_size,
    rpy_from_matrix,
)
from modarm_jax.kinematics.pairs import PAIR_BUCKETS, pair_rule, with_self_pairs
from modarm_jax.kinematics.tables import (
    ModuleTables,
    assemble_chain,
    compact_chain,
    design_indices,
    module_tables,
    pack_spheres,
)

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
    "fk",
    "frames",
    "jacobian",
    "sphere_centres",
    "rot_z",
    "covering_spheres",
    "mjcf_size",
    "homogeneous",
    "rpy_from_matrix",
    "ModuleTables",
    "module_tables",
    "pack_spheres",
    "assemble_chain",
    "design_indices",
    "compact_chain",
    "PAIR_BUCKETS",
    "pair_rule",
    "with_self_pairs",
]

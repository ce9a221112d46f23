"""Batched damped-least-squares inverse kinematics with joint limits and collision checks."""

from modarm_jax.ik.collision import (
    Grid,
    collides,
    grid_collides,
    lane_collision_free,
    lanes_centres,
    lanes_floor_free,
    lanes_frames,
    lanes_sphere_centres,
)
from modarm_jax.ik.config import (
    CONSTRAINTS,
    Boxes,
    IKConfig,
    IKParams,
    IKResult,
    with_constraints,
)
from modarm_jax.ik.driver import solve, solve_on_host
from modarm_jax.ik.fastmath import SINCOS_MAX_ERR, fused_outputs, recip, rsqrt, sincos, wrap_angle
from modarm_jax.ik.feasibility import (
    GRAVITY,
    lanes_feasible_where,
    lanes_holding_torques,
    lanes_self_free,
    lanes_self_free_where,
    lanes_torque_ratio,
)
from modarm_jax.ik.kernel import SoAChain, SoATargets, as_f32_chain, dls_step, pack_chain, soa_chain
from modarm_jax.ik.stage2 import merge_stage2, solve_failures, solve_two_stage, stage2_improves

__all__ = [
    "collides",
    "Grid",
    "grid_collides",
    "lane_collision_free",
    "lanes_centres",
    "lanes_floor_free",
    "lanes_frames",
    "lanes_sphere_centres",
    "IKConfig",
    "IKParams",
    "Boxes",
    "IKResult",
    "CONSTRAINTS",
    "with_constraints",
    "GRAVITY",
    "lanes_self_free",
    "lanes_self_free_where",
    "lanes_feasible_where",
    "lanes_holding_torques",
    "lanes_torque_ratio",
    "solve",
    "solve_on_host",
    "solve_two_stage",
    "solve_failures",
    "merge_stage2",
    "stage2_improves",
    "sincos",
    "recip",
    "rsqrt",
    "wrap_angle",
    "fused_outputs",
    "SINCOS_MAX_ERR",
    "SoAChain",
    "SoATargets",
    "pack_chain",
    "soa_chain",
    "as_f32_chain",
    "dls_step",
]

"""Batched damped-least-squares inverse kinematics with joint limits and collision checks."""

from modarm_jax.ik.fastmath import SINCOS_MAX_ERR, fused_outputs, recip, rsqrt, sincos, wrap_angle
from modarm_jax.ik.solver import (
    Boxes,
    Grid,
    IKConfig,
    IKParams,
    IKResult,
    collides,
    dls_step,
    grid_collides,
    lane_collision_free,
    solve,
    solve_two_stage,
    stage2_improves,
)

__all__ = [
    "sincos",
    "recip",
    "rsqrt",
    "wrap_angle",
    "fused_outputs",
    "SINCOS_MAX_ERR",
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

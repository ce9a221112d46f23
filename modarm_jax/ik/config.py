"""The solver's settings and result types: static IKConfig, numeric IKParams, Boxes, IKResult."""

from __future__ import annotations

import dataclasses

import jax

from modarm_jax import struct
from modarm_jax.errors import ModarmError

__all__ = ["IKConfig", "IKParams", "Boxes", "IKResult", "CONSTRAINTS", "with_constraints"]


@dataclasses.dataclass(frozen=True)
class IKConfig:
    """Static settings that shape the compiled program (hashable; a jit static argument).

    iterations: DLS iterations per lane (rounded up to a multiple of reseed_every); restarts:
    parallel starts per target; reseed_every: lanes that are neither a valid solution nor still
    converging inside the limits get a fresh start every this many iterations (0: never).
    stage2_*: used by solve_two_stage for the targets the first stage failed (stage2_fill: on
    the first stage's program, the batches' spare lanes give them more starts; see
    ik.solve_failures). floor: the plane z = 0 is an obstacle for every collision sphere moved
    by a joint. collision_candidates:
    per target, only the this many restarts with the smallest task error inside the limits
    get the (costly) collision check; a target is reported unreached when all of them collide
    even if a worse restart was free. 0 (or >= restarts) checks every restart.
    self_collision: a solution must not self-collide (ik.feasibility: spheres of modules two or
    more positions apart, IKParams.self_margin). torques: the static torque of every joint,
    holding the arm and the payload still, must be within its effort limit. Both are checked on
    the collision candidates; False for both is the paper's acceptance
    (with_constraints(config, "paper")). self_check_misses: False runs the self-collision
    check only on the candidates that meet the tolerances inside the limits, collision-free
    and within the torques (all that `reached` needs: the search's scorer and the RL env,
    where few do); an unreached target's reported restart is then picked without it.
    physical_reseeds: with either physical check on, this many evenly spaced re-seed rounds
    (every iterations / reseed_every / (physical_reseeds + 1) rounds) also restart the lanes
    that meet the tolerances inside the limits but self-collide, overload a joint or (with
    floor) put a moving sphere below the floor, so that a start that lands on an infeasible
    solution tries again within the same iterations (each
    such round checks only the lanes not cleared by an earlier one; 0, or reseed_every 0:
    never). With every lane a collision candidate, a start that passes the checks at such a
    round within ik.driver.SETTLE (a tenth) of both tolerances is settled: reported with that
    q and its errors, without the remaining iterations' polish, and not checked again; a start
    that passes at such a round but not within SETTLE is polished on and checked again at the
    end, and reported as it was when it passed if its final q fails the tolerances, the limits
    or the checks.
    """

    iterations: int = 96
    restarts: int = 1
    reseed_every: int = 6
    stage2_restarts: int = 8
    stage2_iterations: int = 48
    stage2_min_batch: int = 256
    stage2_fill: bool = True
    floor: bool = True
    collision_candidates: int = 2
    self_collision: bool = True
    torques: bool = True
    self_check_misses: bool = True
    physical_reseeds: int = 3

    @property
    def has_stage2(self) -> bool:
        """Whether the failures of the first stage get a second one."""
        return self.stage2_restarts > 0 and self.stage2_iterations > 0


CONSTRAINTS = ("physical", "paper")  # what a solution must satisfy beyond the tolerances


def with_constraints(config: IKConfig, constraints: str | None) -> IKConfig:
    """config with the acceptance `constraints`: "physical" (no self-collision, static joint
    torques within the efforts: the default) or "paper" (the paper's acceptance: tolerances,
    joint limits, obstacles and floor only); None keeps config as it is."""
    if constraints is None:
        return config
    if constraints not in CONSTRAINTS:
        raise ModarmError(f"constraints: expected one of {CONSTRAINTS}, got {constraints!r}")
    on = constraints == "physical"
    return dataclasses.replace(config, self_collision=on, torques=on)


@struct.dataclass
class IKParams:
    """Numeric solver settings (a pytree of floats; vmappable).

    damping: lambda^2 added to J J^T [m^2]; eps_p [m], eps_n (1 - n.n_ee): success tolerances;
    max_step: per-joint step clip per iteration [rad]; null_gain: pull toward mid-range in the
    null space [1/iteration], scaled by clip((active joints - 6) / 6, 0, 1); dir_weight: weight
    of the direction rows relative to metres [m]; max_err: the task error's norm is clamped to
    this per iteration (trust region) [m]; keep_p [m], keep_n: at a re-seed check, lanes within
    these errors and inside the limits keep converging instead of restarting. self_margin [m]:
    spheres of a checked pair closer than r_a + r_b + self_margin self-collide.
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
    self_margin: float | jax.Array = 0.0


@struct.dataclass
class Boxes:
    """Axis-aligned obstacle boxes: lo, hi [..., K, 3] [m]; mask [..., K] bool (False = padding)."""

    lo: jax.Array
    hi: jax.Array
    mask: jax.Array


@struct.dataclass
class IKResult:
    """Best solution per target: q [B,S] [rad], pos_err [B] [m], dir_err [B] (1 - n.n_ee),
    within_limits, collision_free (obstacles and floor), self_collision_free [B] bool,
    torque_ratio [B] (largest |static torque| / effort over the joints; <= 1 is within the
    limits), reached [B] bool (every criterion the config checks met)."""

    q: jax.Array
    pos_err: jax.Array
    dir_err: jax.Array
    within_limits: jax.Array
    collision_free: jax.Array
    self_collision_free: jax.Array
    torque_ratio: jax.Array
    reached: jax.Array

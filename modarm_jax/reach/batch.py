"""Reachability of designs given as module-index arrays, fully on device (jittable).

`reach_batch` scores D designs x T tasks in one call (chains assembled in jit, one IK lane
per design x task); `make_reach_fn` is the single design / single task form the RL environment
plugs in. Both apply the paper's test: position and direction within tolerance, joint limits
respected, no collision sphere inside an obstacle, target not inside an obstacle.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import objective, struct
from modarm_jax.ik import Boxes, Grid, IKConfig, IKParams, grid_collides, solve
from modarm_jax.kinematics import (
    NUM_SLOTS,
    SMALL_SLOTS,
    ModuleTables,
    assemble_chain,
    compact_chain,
    pack_spheres,
)
from modarm_jax.tasks import CELL, GRID_SHAPE, TASK_SPACE_LO, inside_boxes

__all__ = [
    "DesignScores",
    "reach_batch",
    "make_reach_fn",
    "make_reach_batch_fn",
    "grid_boxes",
    "design_cost",
    "search_slots",
    "slotted_chain",
]


@struct.dataclass
class DesignScores:
    """reached [D,T] bool, pos_err [D,T] [m], dir_err [D,T], score [D,T] (F), q [D,T,S] [rad]."""

    reached: jax.Array
    pos_err: jax.Array
    dir_err: jax.Array
    score: jax.Array
    q: jax.Array


def grid_boxes(occupancy: jax.Array) -> Boxes:
    """Occupancy grid [8,8,4] bool -> Boxes of all 256 cells, masked by occupancy (jittable)."""
    ii, jj, kk = jnp.meshgrid(*(jnp.arange(n) for n in GRID_SHAPE), indexing="ij")
    idx = jnp.stack([ii, jj, kk], axis=-1).reshape(-1, 3).astype(jnp.float32)
    lo = jnp.asarray(TASK_SPACE_LO, jnp.float32) + idx * CELL
    return Boxes(lo=lo, hi=lo + CELL, mask=occupancy.reshape(-1))


def design_joints(tables: ModuleTables, modules: jax.Array) -> jax.Array:
    """Actuated joints of a design given as module indices [N] (-1 = empty)."""
    return jnp.sum(jnp.where(modules >= 0, tables.num_joints[jnp.maximum(modules, 0)], 0))


def design_cost(tables: ModuleTables, modules: jax.Array, w_j, w_m) -> jax.Array:
    """W_J * N_J + W_M * M of a design given as module indices [N] (-1 = empty)."""
    mass = jnp.sum(jnp.where(modules >= 0, tables.mass[jnp.maximum(modules, 0)], 0.0))
    return objective.design_cost(design_joints(tables, modules), mass, w_j, w_m)


def search_slots(tables: ModuleTables, max_modules: int = objective.NMAX) -> int:
    """Joint slots of the solver for designs of up to max_modules modules of these tables: the
    slot bucket (8 or 15) of the most joints such a design can hold, at most 15. A library of
    one-joint modules keeps one slot per module (15) unless max_modules <= 8."""
    most = max_modules * int(np.max(np.asarray(tables.num_joints)))
    return SMALL_SLOTS if most <= SMALL_SLOTS else NUM_SLOTS


SELF_SPHERES = 256  # sphere arrays of a device-assembled chain under the self-collision check


def checked_chain(tables: ModuleTables, modules: jax.Array, num_slots: int, config: IKConfig):
    """(chain, fits) of one design (modules [Nmax]) for the solver: slotted_chain, and under
    the self-collision check (whose cost grows with the square of the sphere count) its
    spheres packed into SELF_SPHERES (all random 15-module designs of the bundled library need
    at most 173); fits: the design's joints fit the slots and its spheres the arrays (a design
    that does not fit is reported unreached). Jittable."""
    chain = slotted_chain(tables, modules, num_slots)
    fits = design_joints(tables, modules) <= num_slots
    if config.self_collision and chain.sphere_radius.shape[-1] > SELF_SPHERES:
        chain, packed = pack_spheres(chain, SELF_SPHERES)
        fits &= packed
    return chain, fits


def slotted_chain(tables: ModuleTables, modules: jax.Array, num_slots: int):
    """The chain of one design (modules [Nmax]) on num_slots joint slots: compacted
    (kinematics.compact_chain) when its module slots Nmax * J are more; jittable."""
    chain = assemble_chain(tables, modules)
    return chain if chain.num_slots <= num_slots else compact_chain(chain, num_slots)


@functools.partial(jax.jit, static_argnames=("config", "num_slots"))
def reach_batch(
    tables: ModuleTables,
    modules: jax.Array,
    target_pos: jax.Array,
    target_dir: jax.Array,
    boxes: Boxes,
    key: jax.Array,
    config: IKConfig = IKConfig(),  # noqa: B008
    params: IKParams = IKParams(),  # noqa: B008
    w_j: float = objective.W_J,
    w_m: float = objective.W_M,
    reach_reward: float = objective.REACH_REWARD,
    num_slots: int = NUM_SLOTS,
    payload=0.0,
) -> DesignScores:
    """Every design (modules [D,N] int32, -1 padded) on every task (target_pos, target_dir
    [T,3], boxes [T,K], payload [kg]: scalar or [T]); tolerances from params. Returns [D,T] arrays; q [D,T,num_slots] holds
    each design's joints first (chain order) when its chain was compacted (slotted_chain).
    num_slots: joint slots of the solver (search_slots); a design with more joints is
    reported unreached."""
    D, T = modules.shape[0], target_pos.shape[0]
    chains, fits = jax.vmap(checked_chain, in_axes=(None, 0, None, None))(
        tables, modules, num_slots, config
    )
    d_idx = jnp.repeat(jnp.arange(D), T)
    t_idx = jnp.tile(jnp.arange(T), D)
    lane_chain = jax.tree.map(lambda x: x[d_idx], chains)
    lane_boxes = jax.tree.map(lambda x: x[t_idx], boxes)
    pay = jnp.asarray(payload, jnp.float32)
    pay = pay if pay.ndim == 0 else pay[t_idx]
    res = solve(
        lane_chain, target_pos[t_idx], target_dir[t_idx], key, lane_boxes, config, params, pay
    )
    inside = inside_boxes(target_pos, boxes.lo, boxes.hi, boxes.mask)  # [T]
    reached = (res.reached & ~inside[t_idx]).reshape(D, T) & fits[:, None]
    cost = jax.vmap(design_cost, in_axes=(None, 0, None, None))(tables, modules, w_j, w_m)
    score = reach_reward * reached - cost[:, None]
    S = res.q.shape[-1]
    return DesignScores(
        reached=reached,
        pos_err=res.pos_err.reshape(D, T),
        dir_err=res.dir_err.reshape(D, T),
        score=score,
        q=res.q.reshape(D, T, S),
    )


def _target_blocked(target_pos: jax.Array, occupancy: jax.Array) -> jax.Array:
    """A target inside (or on the boundary of) an occupied cell is unreachable."""
    return grid_collides(target_pos[None], jnp.full((1,), 1e-6), Grid(occupancy))


def make_reach_fn(tables: ModuleTables, config: IKConfig = IKConfig(restarts=4)):  # noqa: B008
    """reach_fn(key, modules [N], target_pos [3], target_dir [3], occupancy [8,8,4], params)
    -> bool for the environment; params supplies eps_p and eps_n (e.g. env.EnvParams). The
    chain has search_slots(tables) joint slots (designs with more joints never reach). Only
    `reached` is returned, so the self-collision check skips the starts that miss the
    tolerances (IKConfig.self_check_misses); no mid-solve physical re-seeds (physical_reseeds:
    the restarts are the retries, and the environment's step stays as fast)."""
    S = search_slots(tables)
    config = dataclasses.replace(config, self_check_misses=False, physical_reseeds=0)

    def reach_fn(key, modules, target_pos, target_dir, occupancy, params) -> jax.Array:
        chain, fits = checked_chain(tables, modules, S, config)
        prm = IKParams(eps_p=params.eps_p, eps_n=params.eps_n)
        res = solve(chain, target_pos[None], target_dir[None], key, Grid(occupancy), config, prm)
        return res.reached[0] & ~_target_blocked(target_pos, occupancy) & fits

    return reach_fn


def make_reach_batch_fn(tables: ModuleTables, config: IKConfig = IKConfig(restarts=4)):  # noqa: B008
    """The batched form of make_reach_fn: reach_batch_fn(keys [K], modules [K,N],
    target_pos [K,3], target_dir [K,3], occupancy [K,8,8,4], params) -> [K] bool, the same
    answers as vmapping reach_fn (key k gives design k the starts it would get alone), but one
    solve over K per-lane chains with the restarts as the outer lane axis: ~25% faster than
    the vmap, whose [K, restarts] lane layout the CPU vectorizes worse."""
    S = search_slots(tables)
    config = dataclasses.replace(config, self_check_misses=False, physical_reseeds=0)

    def reach_batch_fn(keys, modules, target_pos, target_dir, occupancy, params) -> jax.Array:
        chains, fits = jax.vmap(checked_chain, in_axes=(None, 0, None, None))(
            tables, modules, S, config
        )
        prm = IKParams(eps_p=params.eps_p, eps_n=params.eps_n)
        grid = Grid(occupancy)
        res = solve(chains, target_pos, target_dir, keys, grid, config, prm)
        return res.reached & ~jax.vmap(_target_blocked)(target_pos, occupancy) & fits

    return reach_batch_fn

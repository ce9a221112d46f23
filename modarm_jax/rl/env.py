"""Modular-arm design environment (Whitman et al.) as pure, jittable single-env functions.

State S = (C, T, O): C the modules chosen so far (int32 indices padded with -1, Nmax slots),
T the task (target position [3] [m], unit tool direction [3]), O an occupancy grid over the
task space [-1, 1] x [-1, 1] x [0, 1] m in 0.25 m cells (8 x 8 x 4, bool). An action appends one
module. Valid actions: a base first, never a second base, nothing after an end-effector; the mask
is part of the observation. Adding an end-effector ends the episode with
F(C', T) = reach_reward * reach(C', T) - W_J * N_J(C') - W_M * M(C'); filling Nmax slots without
an end-effector ends it with `fail_reward` (-1); every other step gives 0 (so an episode's return
is its terminal reward). `step` resets automatically when an episode ends. Vmap `reset` and
`step` over environments (and `EnvParams` over hyperparameters) at the call site.

The reach test is pluggable: reach_fn(key, config [Nmax] int32, target_pos [3], target_dir [3],
occupancy [8, 8, 4] bool, params) -> bool (jittable), optionally with its batched form
reach_batch_fn (the same arguments with a leading axis K, -> [K] bool; must equal vmapping
reach_fn) for `step_batch`. `make_toy_reach_fn` is a test stand-in.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from modarm_jax.objective import FAIL_REWARD, NMAX, REACH_REWARD, W_J, W_M
from modarm_jax.tasks import CELL, GRID_SHAPE, TASK_SPACE_LO

__all__ = [
    "GRID_SHAPE",
    "GRID_LOW",
    "CELL_SIZE",
    "NUM_SLOTS",
    "ActionTable",
    "EnvParams",
    "EnvState",
    "Obs",
    "Env",
    "ReachFn",
    "make_env",
    "TaskSet",
    "cells_containing",
    "design_stats",
    "toy_module_table",
    "make_toy_reach_fn",
]

NUM_SLOTS = NMAX
GRID_LOW = tuple(float(x) for x in TASK_SPACE_LO)  # [m] corner of the occupancy grid
CELL_SIZE = CELL  # [m]


@struct.dataclass
class ActionTable:
    """The environment's per-action (per-module) arrays [M]: is_base bool, is_end_effector
    bool, mass [kg], num_joints int32; follow: optional [M, M] bool connector rules
    (Library.follow_matrix: module j may be attached after module i), None = every pair fits."""

    is_base: jax.Array
    is_end_effector: jax.Array
    mass: jax.Array
    num_joints: jax.Array
    follow: jax.Array | None = None

    @property
    def num_modules(self) -> int:
        return int(self.is_base.shape[-1])


@struct.dataclass
class EnvParams:
    """Vmappable environment parameters (every field a pytree leaf).

    eps_p [m], eps_n (1 - n.n_ee, as ik.IKParams): success tolerances for reach_fn; w_j [1/joint],
    w_m [1/kg]: design cost weights; p_o: per-cell obstacle probability; target_low/high [m]:
    box the target position is drawn from; reach_reward, fail_reward: reward constants;
    fail_cost: weight of the built design's cost W_J*N_J + W_M*M added to the failure penalty
    (0 = the paper's plain -1; 1 makes giving up never cheaper than finishing the same design).
    """

    eps_p: float = 0.1
    eps_n: float = 0.1
    w_j: float = W_J
    w_m: float = W_M
    p_o: float = 0.005
    target_low: tuple[float, float, float] = (-0.5, -0.5, 0.0)
    target_high: tuple[float, float, float] = (0.5, 0.5, 1.0)
    reach_reward: float = REACH_REWARD
    fail_reward: float = FAIL_REWARD
    fail_cost: float = 0.0


@struct.dataclass
class EnvState:
    """config [Nmax] int32 (-1 padded), target_pos [3] [m], target_dir [3] (unit),
    occupancy GRID_SHAPE bool, num_modules int32."""

    config: jax.Array
    target_pos: jax.Array
    target_dir: jax.Array
    occupancy: jax.Array
    num_modules: jax.Array


@struct.dataclass
class Obs:
    """config [Nmax] int32 (-1 padded), task [6] (target position [m], unit direction),
    occupancy GRID_SHAPE bool, mask [M] bool (valid actions)."""

    config: jax.Array
    task: jax.Array
    occupancy: jax.Array
    mask: jax.Array


ReachFn = Callable[[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array, EnvParams], jax.Array]


def cells_containing(point: jax.Array) -> jax.Array:
    """GRID_SHAPE bool: cells whose closed box contains `point` [3] [m] (1 cell inside a cell,
    up to 8 on shared faces/corners; e.g. the 4 floor cells around the origin)."""
    centres = [
        GRID_LOW[d] + CELL_SIZE * (jnp.arange(GRID_SHAPE[d], dtype=jnp.float32) + 0.5)
        for d in range(3)
    ]
    half = 0.5 * CELL_SIZE + 1e-6
    inside = [jnp.abs(point[d] - centres[d]) <= half for d in range(3)]
    return inside[0][:, None, None] & inside[1][None, :, None] & inside[2][None, None, :]


def design_stats(table: ActionTable, config: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(number of joints N_J int32, total mass M [kg]) of a -1 padded config [Nmax]."""
    filled = config >= 0
    idx = jnp.clip(config, 0, table.num_modules - 1)
    nj = jnp.sum(jnp.where(filled, table.num_joints[idx], 0))
    mass = jnp.sum(jnp.where(filled, table.mass[idx], 0.0))
    return nj.astype(jnp.int32), mass


@dataclass(frozen=True, eq=False)
class Env:
    """Bundle of pure functions for one environment (vmap them at the call site).

    reset(key, params) -> (obs, state)
    step(key, state, action, params) -> (obs, state, reward, done, info); resets when done.
    step_batch(keys [E], states [E], actions [E], params): the same over E envs, running the
    reach test only where an end-effector was added.
    action_mask(config) -> [M] bool.  observe(state) -> Obs.
    """

    table: ActionTable
    num_slots: int
    num_actions: int
    reset: Callable
    step: Callable
    step_batch: Callable
    action_mask: Callable
    observe: Callable
    grid_shape: tuple[int, int, int] = GRID_SHAPE


@struct.dataclass
class TaskSet:
    """A fixed set of T tasks episodes draw from uniformly: target_pos [T,3] [m], target_dir
    [T,3] (unit), occupancy [T,8,8,4] bool."""

    target_pos: jax.Array
    target_dir: jax.Array
    occupancy: jax.Array


def _action_mask(table: ActionTable, num_slots: int, config: jax.Array) -> jax.Array:
    """[M] bool valid actions after the -1 padded `config` [num_slots]: a base first, never a
    second base, only modules that fit after the last (connector rules), nothing after an
    end-effector or once every slot is filled."""
    m = table.num_modules
    n = jnp.sum(config >= 0)
    last = config[jnp.clip(n - 1, 0, num_slots - 1)]
    last_ee = (n > 0) & table.is_end_effector[jnp.clip(last, 0, m - 1)]
    mask = jnp.where(n == 0, table.is_base, ~table.is_base)
    if table.follow is not None:  # connector rules: only modules that fit after the last
        mask = mask & ((n == 0) | table.follow[jnp.clip(last, 0, m - 1)])
    return mask & ~last_ee & (n < num_slots)


def _draw_task(
    key: jax.Array, params: EnvParams, task_set: TaskSet | None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """An episode's task: (target position [3] [m], unit direction [3], occupancy GRID_SHAPE
    bool), random within the EnvParams bounds, or one of `task_set` drawn uniformly."""
    # one uniform draw for everything (each PRNG call costs seconds of CPU compile time)
    cells = int(np.prod(GRID_SHAPE))
    u = jax.random.uniform(key, (5 + cells,), jnp.float32)
    low = jnp.asarray(params.target_low, jnp.float32)
    high = jnp.asarray(params.target_high, jnp.float32)
    pos = low + (high - low) * u[:3]
    # uniform on the unit sphere (Archimedes): z ~ U[-1, 1], azimuth ~ U[0, 2 pi)
    z = 2.0 * u[3] - 1.0
    phi = 2.0 * jnp.pi * u[4]
    r = jnp.sqrt(jnp.maximum(1.0 - z * z, 0.0))
    d = jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), z])
    occ = (u[5:] < params.p_o).reshape(GRID_SHAPE)
    occ = occ & ~cells_containing(jnp.zeros(3)) & ~cells_containing(pos)
    if task_set is not None:
        n_tasks = task_set.target_pos.shape[0]
        i = jnp.minimum((u[0] * n_tasks).astype(jnp.int32), n_tasks - 1)
        pos = task_set.target_pos[i]
        d = task_set.target_dir[i]
        occ = task_set.occupancy[i]
    return pos, d, occ


def _outcome(table: ActionTable, config, done_ee, done_fail, reached, params: EnvParams):
    """(reward, done, N_J, M) of one env's step: F(C', T) when an end-effector was added,
    fail_reward (minus fail_cost times the design cost) when the episode failed, else 0."""
    nj, mass = design_stats(table, config)
    design_reward = params.reach_reward * reached - params.w_j * nj - params.w_m * mass
    done = done_ee | done_fail
    cost = params.w_j * nj + params.w_m * mass
    fail = params.fail_reward - params.fail_cost * cost
    reward = jnp.where(done_ee, design_reward, jnp.where(done_fail, fail, 0.0))
    return reward, done, nj, mass


def _packed(need: jax.Array, fn: Callable, out, K: int):
    """`out` (a pytree of [E, ...] arrays) with fn(idx [K]) written at the envs `need` [E]
    selects, K at a time (a loop whose trip count is the number of groups needed)."""
    E = need.shape[0]
    order = jnp.argsort(~need, stable=True)  # the envs needing it first
    order = jnp.concatenate([order, jnp.full(((-E) % K,), E, order.dtype)])
    count = jnp.sum(need)

    def group(i, out):
        idx = jax.lax.dynamic_slice(order, (i * K,), (K,))
        safe = jnp.minimum(idx, E - 1)
        use = (i * K + jnp.arange(K)) < count
        tgt = jnp.where(use, idx, E)  # E: dropped (padding or not needed)
        # in a cond on `use`: with one group (E <= 4) fn's inputs do not depend on the
        # loop index, and XLA's loop-invariant code motion moved fn (the whole reach
        # test) in front of the loop, where it ran on every step even when the loop
        # made no trip. (Under vmap the loop runs while any lane needs a trip.) When
        # skipped, every target is E (dropped): any values of out's shape will do.
        new = jax.lax.cond(jnp.any(use), fn, lambda s: jax.tree.map(lambda o: o[s], out), safe)
        return jax.tree.map(lambda o, v: o.at[tgt].set(v, mode="drop"), out, new)

    return jax.lax.fori_loop(0, (count + K - 1) // K, group, out)


def make_env(
    table: ActionTable,
    reach_fn: ReachFn,
    num_slots: int = NUM_SLOTS,
    task_set: TaskSet | None = None,
    reach_batch_fn: Callable | None = None,
) -> Env:
    """Build the environment for a module library `table` and a jittable `reach_fn`. Episodes
    draw random tasks (EnvParams bounds, p_o), or uniformly from `task_set` when given.
    `reach_batch_fn`: reach_fn's batched form for step_batch (default: vmap of reach_fn)."""
    m = table.num_modules
    if reach_batch_fn is None:
        reach_batch_fn = jax.vmap(reach_fn, in_axes=(0, 0, 0, 0, 0, None))

    # --- phase: observe ---
    def action_mask(config: jax.Array) -> jax.Array:
        return _action_mask(table, num_slots, config)

    def observe(state: EnvState) -> Obs:
        return Obs(
            config=state.config,
            task=jnp.concatenate([state.target_pos, state.target_dir]),
            occupancy=state.occupancy,
            mask=action_mask(state.config),
        )

    # --- phase: reset ---
    def reset(key: jax.Array, params: EnvParams) -> tuple[Obs, EnvState]:
        pos, d, occ = _draw_task(key, params, task_set)
        state = EnvState(
            config=jnp.full((num_slots,), -1, jnp.int32),
            target_pos=pos,
            target_dir=d,
            occupancy=occ,
            num_modules=jnp.zeros((), jnp.int32),
        )
        return observe(state), state

    # --- phase: step (one env) ---
    def _advance(state: EnvState, action: jax.Array):
        """Append `action`: (config', valid, done_ee, done_fail) for one env."""
        action = jnp.asarray(action, jnp.int32)
        valid = action_mask(state.config)[jnp.clip(action, 0, m - 1)] & (action >= 0) & (action < m)
        a = jnp.clip(action, 0, m - 1)
        n = state.num_modules
        config = jnp.where(jnp.arange(num_slots) == n, a, state.config)
        is_ee = table.is_end_effector[a]
        done_ee = valid & is_ee
        done_fail = ~valid | (~is_ee & (n + 1 >= num_slots))
        return config, valid, done_ee, done_fail

    def _finish(state, config, valid, done_ee, done_fail, reached, reset_state, params):
        """Reward, automatic reset (to `reset_state`) and info for one env, given the reach
        flag."""
        reward, done, nj, mass = _outcome(table, config, done_ee, done_fail, reached, params)
        next_state = state.replace(config=config, num_modules=state.num_modules + 1)
        new_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, next_state)
        info = {
            "success": done_ee & reached,
            "invalid": ~valid,
            "final_config": config,
            "num_joints": nj,
            "mass": mass,
        }
        return observe(new_state), new_state, reward.astype(jnp.float32), done, info

    def step(key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        k_reach, k_reset = jax.random.split(key)
        config, valid, done_ee, done_fail = _advance(state, action)
        reached = jnp.asarray(
            reach_fn(k_reach, config, state.target_pos, state.target_dir, state.occupancy, params),
            jnp.bool_,
        )
        _, reset_state = reset(k_reset, params)
        return _finish(state, config, valid, done_ee, done_fail, reached, reset_state, params)

    # --- phase: step (a batch of envs) ---
    def step_batch(keys: jax.Array, states: EnvState, actions: jax.Array, params: EnvParams):
        """`step` over a batch [E] of envs (same results as vmap(step)), but the reach test runs
        only for the envs that just added an end-effector, and the reset only for the envs
        whose episode ended: they are packed into groups of K = min(E, max(4, ceil(E/8)))
        lanes and processed group by group (a loop whose trip count is the number of groups
        needed, also under vmap), instead of all E every step. (About 1 in 9 steps ends an
        episode under a random policy, so one group is usually enough.)"""
        E = actions.shape[0]
        K = min(E, max(4, -(-E // 8)))
        kr = jax.vmap(jax.random.split)(keys)
        k_reach, k_reset = kr[:, 0], kr[:, 1]
        config, valid, done_ee, done_fail = jax.vmap(_advance)(states, actions)

        def reach_group(idx):
            return reach_batch_fn(
                k_reach[idx], config[idx], states.target_pos[idx], states.target_dir[idx],
                states.occupancy[idx], params,
            )  # fmt: skip

        def reset_group(idx):
            return jax.vmap(reset, in_axes=(0, None))(k_reset[idx], params)[1]

        reached = _packed(done_ee, reach_group, jnp.zeros((E,), jnp.bool_), K)
        reset_states = _packed(done_ee | done_fail, reset_group, states, K)  # used where done
        return jax.vmap(_finish, in_axes=(0, 0, 0, 0, 0, 0, 0, None))(
            states, config, valid, done_ee, done_fail, reached, reset_states, params
        )

    return Env(
        table=table,
        num_slots=num_slots,
        num_actions=m,
        reset=reset,
        step=step,
        step_batch=step_batch,
        action_mask=action_mask,
        observe=observe,
    )


# --- toy library (test / benchmark stand-in for the real IK) --------------------------------


def toy_module_table() -> tuple[ActionTable, np.ndarray]:
    """A 7-module toy library and per-module "lengths" [m]:
    0 base A (1.0 kg, 0 joints), 1 base B (3.0 kg, 1 joint), 2 joint J (0.5 kg, 1 joint, 0.3 m),
    3 link L (0.4 kg, 0.5 m), 4 double joint (2.0 kg, 2 joints, 0.2 m), 5 short link (0.3 kg,
    0.1 m), 6 end-effector (0.1 kg); bases and the end-effector are 0.1 m long."""
    table = ActionTable(
        is_base=jnp.array([True, True, False, False, False, False, False]),
        is_end_effector=jnp.array([False, False, False, False, False, False, True]),
        mass=jnp.array([1.0, 3.0, 0.5, 0.4, 2.0, 0.3, 0.1], jnp.float32),
        num_joints=jnp.array([0, 1, 1, 0, 2, 0, 0], jnp.int32),
    )
    lengths = np.array([0.1, 0.1, 0.3, 0.5, 0.2, 0.1, 0.1], np.float32)
    return table, lengths


def make_toy_reach_fn(table: ActionTable, lengths, min_joints: int = 2) -> ReachFn:
    """Toy reach: reached iff N_J >= min_joints and the summed module lengths >= |target| [m].
    Ignores the key, direction and obstacles."""
    lengths = jnp.asarray(lengths, jnp.float32)

    def reach_fn(key, config, target_pos, target_dir, occupancy, params) -> jax.Array:
        del key, target_dir, occupancy, params
        filled = config >= 0
        idx = jnp.clip(config, 0, lengths.shape[0] - 1)
        total_len = jnp.sum(jnp.where(filled, lengths[idx], 0.0))
        nj, _ = design_stats(table, config)
        return (nj >= min_joints) & (total_len >= jnp.linalg.norm(target_pos))

    return reach_fn

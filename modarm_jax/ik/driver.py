"""The solver's driver: `solve` (batched DLS with restarts and re-seeding, then the collision
check of the best candidates and the pick of the best restart per target) and `solve_on_host`
(the same through the program cache, for host code); the second stage is ik.stage2.

Iterates are unclamped and wrapped to within pi of each joint's mid-range; lanes that are not
yet a valid solution are re-seeded every `reseed_every` iterations, and the limits are checked
at the end.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import program_cache
from modarm_jax.ik.collision import (
    Grid,
    free_given_centres,
    lanes_centres,
    lanes_floor_free,
    lanes_frames,
    lanes_sphere_centres,
)
from modarm_jax.ik.config import Boxes, IKConfig, IKParams, IKResult
from modarm_jax.ik.fastmath import fused_outputs
from modarm_jax.ik.feasibility import (
    lanes_feasible_where,
    lanes_self_free,
    lanes_self_free_where,
    lanes_torque_ratio,
)
from modarm_jax.ik.kernel import (
    as_f32_chain,
    dls_step,
    pack_chain,
    pack_targets,
    reseed,
    reseed_where,
    seed,
    soa_errors,
    unpack_chain,
    unpack_targets,
)
from modarm_jax.kinematics import Chain

__all__ = ["solve", "solve_on_host"]

# at a physical re-seed checkpoint, a start that passes the physical checks within this share of
# both tolerances is settled: reported with that q (no further polish) and not checked again
SETTLE = 0.1


def solve(
    chain: Chain,
    target_pos: jax.Array,
    target_dir: jax.Array,
    key: jax.Array,
    boxes: Boxes | None = None,
    config: IKConfig = IKConfig(),  # noqa: B008 (frozen, hashable)
    params: IKParams = IKParams(),  # noqa: B008
    payload=0.0,
) -> IKResult:
    """Solve B position + tool-direction targets by batched DLS with restarts (jittable).

    chain: one unbatched Chain shared by all targets, or a Chain with leading axis B.
    target_pos [B,3] [m], target_dir [B,3] (normalised here); key: PRNG key for the starts,
    or one key per target ([B] typed keys or [B,2] raw): then target b gets exactly the starts a
    one-target solve with key b would get, so batching envs does not change their answers.
    boxes: None, shared Boxes [K], or per-target Boxes [B,K]; or a Grid (shared [nx,ny,nz] or
    per-target [B,nx,ny,nz]). payload [kg] (scalar or [B]): held at the tool point in the static
    torque check. Returns the best restart per target.
    """
    return _solve(chain, target_pos, target_dir, key, boxes, config, params, payload)


@functools.partial(jax.jit, static_argnums=5)
def _solve(chain, target_pos, target_dir, key, boxes, config: IKConfig, params, payload):
    """solve's jitted body, every argument positional: jit keys its cache on how arguments are
    passed, so calls with and without keywords (or defaults) share this one program."""
    chain, boxes, target_pos, target_dir = _solver_inputs(chain, boxes, target_pos, target_dir)
    B = target_pos.shape[0]
    S = chain.num_slots
    R = config.restarts
    # the loop bodies unpack P, T and u0 themselves (see pack_chain)
    P = pack_chain(chain)
    T = pack_targets(target_pos, target_dir)
    u0 = _start_fractions(key, S, R, B)
    C = config.collision_candidates
    checks = boxes is not None or config.floor or config.self_collision or config.torques
    physical = None
    if config.physical_reseeds and (config.self_collision or config.torques):
        physical = functools.partial(_physical, chain, P, config, params, payload)
    # every lane's physical checks in the loop's last round (one copy of their program) when
    # every lane is a collision candidate and needs them
    in_loop = physical is not None and config.self_check_misses and S > 0 and not 0 < C < R
    q_lanes, pe2, dir_err, within, physical_checks = _iterate(
        P, T, u0, config, params, physical, in_loop
    )
    pos_err = jnp.sqrt(pe2)
    err = task_error(pos_err, dir_err, params.eps_p, params.eps_n)
    lanes = (q_lanes, pos_err, dir_err, within, err)
    if in_loop:
        self_free, ground, ratio = physical_checks
        free = _lanes_free(chain, P, q_lanes, boxes, config.floor, ground)
    else:
        if checks and 0 < C < R:
            lanes = _collision_candidates(lanes, C, params)
        free, self_free, ratio = _lanes_feasible(chain, P, lanes, boxes, config, params, payload)
    q_lanes, pos_err, dir_err, within, err = lanes
    return _best_restart(q_lanes, pos_err, dir_err, within, err, free, self_free, ratio, params)


def _physical(chain, P, config: IKConfig, params: IKParams, payload, q_lanes, need):
    """(self_collision_free, floor_free, torque_ratio) [R, B] of the lanes `need` of q_lanes
    [R, B, S] ((True, True, 0) elsewhere): the physical checks of config and its floor, without
    obstacles."""
    margin = params.self_margin
    checks = (config.self_collision, config.torques, config.floor)
    return lanes_feasible_where(chain, P, q_lanes, need, payload, margin, *checks)


def _lanes_feasible(chain, P, lanes, boxes, config: IKConfig, params: IKParams, payload):
    """(collision_free, self_collision_free, torque_ratio) [R, B] of the lanes (q_lanes,
    pos_err, dir_err, within, err); the checks the config leaves out pass (True, True, 0).
    Without config.self_check_misses only the lanes that meet the tolerances inside the limits,
    collision-free and within the torques get the self-collision check (True elsewhere)."""
    q_lanes, pos_err, dir_err, within = lanes[:4]
    R, B = q_lanes.shape[:2]
    Fr = lanes_frames(P, q_lanes) if config.self_collision or config.torques else None
    # one shared chain's sphere centres, computed once for its self-collision and floor checks
    X, ground = None, None
    if config.self_collision and config.self_check_misses and chain.sphere_radius.ndim == 1:
        X = lanes_centres(chain, Fr)
        ground = lanes_floor_free(chain, P, q_lanes, X) if config.floor else None
    free = _lanes_free(chain, P, q_lanes, boxes, config.floor, ground)
    ratio = jnp.zeros((R, B), jnp.float32)
    if config.torques:
        ratio = lanes_torque_ratio(chain, P, q_lanes, payload, Fr)
    self_free = jnp.ones((R, B), bool)
    if config.self_collision and config.self_check_misses:
        self_free = lanes_self_free(chain, P, q_lanes, params.self_margin, Fr, X)
    elif config.self_collision:
        met = (pos_err <= params.eps_p) & (dir_err <= params.eps_n) & within
        need = met & free & (ratio <= 1.0)
        self_free = lanes_self_free_where(chain, P, q_lanes, need, params.self_margin, Fr)
    return free, self_free, ratio


def solve_on_host(
    chain: Chain,
    target_pos,
    target_dir,
    key,
    boxes: Boxes | None = None,
    config: IKConfig = IKConfig(),  # noqa: B008
    params: IKParams = IKParams(),  # noqa: B008
    payload=0.0,
) -> IKResult:
    """`solve` for host code, with numpy results: through program_cache, so that a later
    process with the same shapes loads the compiled program instead of tracing, lowering and
    compiling it again. A batch of at most SMALL_BATCH targets compiles with SMALL_OPTIONS."""

    def run(chain, target_pos, target_dir, key, boxes, params, payload):
        return solve(chain, target_pos, target_dir, key, boxes, config, params, payload)

    payload = np.asarray(payload, np.float32)
    args = (chain, target_pos, target_dir, key, boxes, params, payload)
    small = np.shape(target_pos)[0] <= SMALL_BATCH and jax.default_backend() == "cpu"
    options = SMALL_OPTIONS if small else ()
    return jax.device_get(program_cache.call("ik_solve", run, args, config, options))


# XLA:CPU's legacy loop emitters instead of its fusion emitters for a solver batch of at most
# SMALL_BATCH targets (a check of a few designs, a search's final check): ~20% less compile time
# (shared chain, 256 targets: 6.8-8.1 -> 5.2-6.2 s) at the same speed or faster (3.4-3.8 against
# 4.0-5.2 ms per call; one chain per target: 48-52 -> 29-37 ms). Larger batches keep the fusion
# emitters, which run 4096 targets ~1.4x faster.
SMALL_BATCH = 256
SMALL_OPTIONS = (("xla_cpu_use_fusion_emitters", False),)


def _solver_inputs(chain: Chain, boxes, target_pos, target_dir):
    """The solver's dtypes: a float32 chain, float32 boxes with a bool mask (or a bool grid),
    float32 targets with unit directions."""
    chain = as_f32_chain(chain)
    if isinstance(boxes, Grid):
        boxes = boxes.replace(occupancy=jnp.asarray(boxes.occupancy, bool))
    elif boxes is not None:
        boxes = Boxes(
            jnp.asarray(boxes.lo, jnp.float32),
            jnp.asarray(boxes.hi, jnp.float32),
            jnp.asarray(boxes.mask, bool),
        )
    target_pos = jnp.asarray(target_pos, jnp.float32)
    target_dir = jnp.asarray(target_dir, jnp.float32)
    target_dir = target_dir / jnp.maximum(
        jnp.linalg.norm(target_dir, axis=-1, keepdims=True), 1e-12
    )
    return chain, boxes, target_pos, target_dir


def _start_fractions(key: jax.Array, S: int, R: int, B: int) -> jax.Array:
    """Uniform fractions u0 [S, R, B] of each joint's range for the starts: from one key, or
    from one key per target (target b gets what a one-target call with key b would get)."""
    key = jnp.asarray(key)
    typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
    if key.ndim == (1 if typed else 2):  # per-target keys
        u0 = jax.vmap(lambda k: jax.random.uniform(k, (S, R, 1), jnp.float32))(key)
        return jnp.moveaxis(u0[..., 0], 0, -1)  # [S, R, B]
    return jax.random.uniform(key, (S, R, B), jnp.float32)


def _iterate(P, T, u0, config: IKConfig, params: IKParams, physical=None, final_checks=False):
    """The DLS iterations of every lane from the starts u0 [S, R, B] of the packed chain P and
    targets T: q_lanes [R, B, S] [rad], squared position error [R, B] [m^2], direction error
    [R, B] and within-limits flag [R, B] of the final iterate, and (self_collision_free,
    floor_free, torque_ratio) [R, B] of it when final_checks (else None). With `physical`
    (q_lanes, need [R, B]) -> (self_collision_free, floor_free, torque_ratio) of the lanes
    need, config.physical_reseeds evenly spaced re-seed rounds also restart the valid lanes
    (tolerances met inside the limits) that self-collide, overload a joint or, with
    config.floor, put a moving sphere below the floor."""
    S, R, B = u0.shape
    c, t = unpack_chain(P, S), unpack_targets(T)
    if S == 0:  # a fixed tool: only the check
        pe2, dir_err, within = (jnp.broadcast_to(x, (R, B)) for x in soa_errors((), c, t))
        return jnp.zeros((R, B, 0), jnp.float32), pe2, dir_err, within, None
    # q is carried as one [S, R, B] array: a loop body of a few thunks runs sequentially
    # (XLA:CPU's thunk executor otherwise schedules the 15 per-slot copies of a tuple
    # carry as a task graph, ~10 us per DLS iteration)
    Q = jnp.stack(fused_outputs(*(seed(u0[k], c, k) for k in range(S))))
    # Rounds of `every` fused DLS steps, each followed by one fused check + re-seed kernel
    # (a no-op in the last round) that also returns the errors of the final q.
    every = config.reseed_every if config.reseed_every > 0 else config.iterations
    rounds = -(-config.iterations // every)  # iterations rounded up to whole rounds

    def dls_body(i, Q):
        q = tuple(Q[k] for k in range(S))
        return jnp.stack(dls_step(q, unpack_chain(P, S), unpack_targets(T), params))

    def round_body(rnd, carry):
        Q = jax.lax.fori_loop(0, every, dls_body, carry[0])
        rnd = rnd + 1
        c, t = unpack_chain(P, S), unpack_targets(T)
        q = tuple(Q[k] for k in range(S))
        u = tuple(u0[k] for k in range(S))
        out = reseed(q, c, t, params, u, rnd.astype(jnp.float32), rnd == rounds)
        carry = (jnp.stack(out[:S]), *out[S:], *carry[4:])
        if physical is None:
            return carry
        on = (rnd % per == 0) & (rnd // per <= config.physical_reseeds) & (rnd < rounds)
        on = on | (final_checks & (rnd == rounds))
        return jax.lax.cond(on, checkpoint, lambda rnd, carry: carry, rnd, carry)

    per = max(1, rounds // (config.physical_reseeds + 1))  # rounds between the checkpoints

    def checkpoint(rnd, carry):
        """Restart the valid lanes that are physically infeasible; keep the q, errors and
        torque ratio of the feasible ones as they are here (`passed`). Those that meet SETTLE
        of the tolerances are settled (_settled: reported with this q, its errors and its
        checks). Lanes that passed an earlier checkpoint (`cleared`) are not checked again,
        except, in the last round, every lane not settled; a passed lane whose last-round q
        fails is reported as it passed (_reported)."""
        Q, pe2, dir_err, within, cleared, free, ground, ratio = carry[:8]
        Qs, pe2s, dirs, passed, ratios = carry[8:]
        ok = _meets(pe2, dir_err, within, params)
        last = rnd == rounds
        need = (ok & ~cleared) | (last & ~_settled(passed, pe2s, dirs, params))
        checked = physical(jnp.moveaxis(Q, 0, -1), need)
        kept = (free, ground, ratio)
        free, ground, ratio = (jnp.where(need, a, b) for a, b in zip(checked, kept, strict=True))
        fresh = ok & ~cleared & ~last
        feasible = free & ground & (ratio <= 1.0)
        bad = fresh & ~feasible
        passes = fresh & feasible & final_checks
        Qs, pe2s, dirs, ratios = (
            jnp.where(passes, a, b)
            for a, b in ((Q, Qs), (pe2, pe2s), (dir_err, dirs), (ratio, ratios))
        )
        u = tuple(u0[k] for k in range(S))
        q = tuple(Q[k] for k in range(S))
        q = reseed_where(q, unpack_chain(P, S), u, rnd.astype(jnp.float32) - 0.5, bad)
        cleared = (ok & ~bad) | cleared
        flags = (cleared, free, ground, ratio)
        return (jnp.stack(q), pe2, dir_err, within, *flags, Qs, pe2s, dirs, passed | passes, ratios)

    zeros = jnp.zeros((R, B), jnp.float32)
    carry = (Q, zeros, zeros, zeros)
    if physical is not None:
        flags = (zeros > 1, zeros < 1, zeros < 1, zeros)  # cleared, free, ground, ratio
        carry = (*carry, *flags, Q, zeros, zeros, zeros > 1, zeros)
    out = jax.lax.fori_loop(0, rounds, round_body, carry)
    Q, pe2, dir_err, within = out[:4]
    checks = out[5:8] if final_checks else None
    if physical is not None and final_checks:
        Qs, pe2s, dirs, passed, ratios = out[8:]
        final = (Q, pe2, dir_err, within, *out[5:8])
        reported = _reported(final, (Qs, pe2s, dirs, ratios), passed, params)
        Q, pe2, dir_err, within = reported[:4]
        checks = reported[4:]
    return jnp.moveaxis(Q, 0, -1), pe2, dir_err, within > 0.5, checks  # q_lanes [R, B, S]


def _meets(pe2, dir_err, within, params: IKParams) -> jax.Array:
    """Squared position error [m^2], direction error and within-limits flag (0/1) meet the
    tolerances inside the limits."""
    return (pe2 <= params.eps_p * params.eps_p) & (dir_err <= params.eps_n) & (within > 0.5)


def _settled(passed, pe2p, dir_p, params: IKParams) -> jax.Array:
    """The lanes that passed a checkpoint within SETTLE of both tolerances (errors pe2p [m^2],
    dir_p where they passed): reported as they passed, not checked again."""
    tight = (pe2p <= (SETTLE * params.eps_p) ** 2) & (dir_p <= SETTLE * params.eps_n)
    return passed & tight


def _reported(final: tuple, at_pass: tuple, passed, params: IKParams) -> tuple:
    """The lanes' reported (Q [S, R, B], pos_err2, dir_err, within (0/1), self_collision_free,
    floor_free, torque_ratio) [R, B]: those of the final iterate (final), except for the
    settled lanes (_settled) and the lanes whose final iterate misses the tolerances, the
    limits or the checks after they passed a checkpoint (passed): those as they were there
    (at_pass: Q, pos_err2, dir_err, torque_ratio; inside the limits, free of self-collision and
    above the floor)."""
    Q, pe2, dir_err, within, free, ground, ratio = final
    Qp, pe2p, dir_p, ratio_p = at_pass
    ok = _meets(pe2, dir_err, within, params)
    settled = _settled(passed, pe2p, dir_p, params)
    use = settled | (passed & ~(ok & free & ground & (ratio <= 1.0)))
    return (
        jnp.where(use, Qp, Q),
        jnp.where(use, pe2p, pe2),
        jnp.where(use, dir_p, dir_err),
        jnp.where(use, 1.0, within),
        free | use,
        ground | use,
        jnp.where(use, ratio_p, ratio),
    )


def _collision_candidates(lanes: tuple, C: int, params: IKParams) -> tuple:
    """The C restarts per target that get the collision check, of the lanes (q_lanes, pos_err,
    dir_err, within, err) [R, B, ...]: the first C restarts (in restart order, so that float
    rounding cannot reorder equally good ones) meeting the tolerances inside the limits, then
    the ones with the smallest error inside the limits, then the rest."""
    _, pos_err, dir_err, within, err = lanes
    R, B = pos_err.shape
    tol_ok = (pos_err <= params.eps_p) & (dir_err <= params.eps_n) & within
    order = jnp.arange(R, dtype=jnp.float32)[:, None]
    rank = jnp.where(tol_ok, order, jnp.where(within, 1e3 + err, 1e9 + err))
    cand = jnp.sort(jnp.argsort(rank, axis=0)[:C], axis=0)  # [C, B], restart order

    def take(x):
        return jnp.take_along_axis(x, cand.reshape(C, B, *([1] * (x.ndim - 2))), axis=0)

    return tuple(take(x) for x in lanes)


def _lanes_free(
    chain: Chain,
    P: jax.Array,
    q_lanes: jax.Array,
    boxes: Boxes | Grid | None,
    floor: bool,
    floor_free: jax.Array | None = None,
) -> jax.Array:
    """Collision-free flags [R, B] of the lanes q_lanes [R, B, S] (obstacles and floor). A box
    set whose every box is padding (tasks without obstacles) gets the floor check only. With
    floor_free [R, B], the lanes' floor flags computed already (from a shared chain's sphere
    centres, or by the in-loop checks), the floor is not tested again: they are read outside
    the branch on the boxes (a branch whose operands included the sphere centres made a
    4096-target solve ~1.3x slower)."""
    R, B = q_lanes.shape[:2]
    chain_axis = 0 if chain.lower.ndim == 2 else None
    if not floor:
        floor_free = jnp.ones((R, B), bool)
    test_floor = floor_free is None

    def checked(bx):
        box_axis = None
        if isinstance(bx, Grid):
            box_axis = None if bx.occupancy.ndim == 3 else 0
        elif bx is not None:
            box_axis = None if bx.mask.ndim == 1 else 0
        centres = lanes_sphere_centres(chain, P, q_lanes)  # [R, B, P, 3]

        def lane_free(ct, rad, slot, bx):
            return free_given_centres(ct, rad, slot, bx, test_floor)

        f = jax.vmap(lane_free, in_axes=(0, chain_axis, chain_axis, box_axis))  # over targets
        f = jax.vmap(f, in_axes=(0, None, None, None))  # over restarts
        free = f(centres, chain.sphere_radius, chain.sphere_slot, bx)
        return free if test_floor else free & floor_free

    def floor_only(_=None):
        if not test_floor:
            return floor_free
        return lanes_floor_free(chain, P, q_lanes) if chain_axis is None else checked(None)

    if boxes is None:
        return floor_only()
    if isinstance(boxes, Grid):
        return checked(boxes)
    return jax.lax.cond(jnp.any(boxes.mask), checked, floor_only, boxes)


def task_error(pos_err, dir_err, eps_p, eps_n, xp=jnp):
    """A lane's error relative to its tolerances, max(pos_err / eps_p, dir_err / eps_n) (<= 1
    meets both); jax arrays, or numpy ones with xp=np (the second stage's host code)."""
    return xp.maximum(pos_err / eps_p, dir_err / eps_n)


def restart_score(ok, err, valid, xp=jnp):
    """The score by which a target's best restart is picked (the smallest): -1 where it meets
    every criterion (ok), else its error (task_error) plus 1e6 unless
    it is inside the limits and feasible (valid); jax arrays, or numpy ones with xp=np (the
    second stage's pick, ik.solve_failures)."""
    return xp.where(ok, -1.0, err + xp.where(valid, 0.0, 1e6))


def _best_restart(
    q_lanes, pos_err, dir_err, within, err, free, self_free, ratio, params: IKParams
) -> IKResult:
    """The best restart per target: a valid one if any, else the smallest error, preferring
    lanes inside the limits and feasible (collision-free, no self-collision, torques within the
    efforts)."""
    feasible = free & self_free & (ratio <= 1.0)
    ok = (pos_err <= params.eps_p) & (dir_err <= params.eps_n) & within & feasible
    best = jnp.argmin(restart_score(ok, err, within & feasible), axis=0)  # [B]

    def pick(x):
        return jnp.take_along_axis(x, best[None, :, *([None] * (x.ndim - 2))], axis=0)[0]

    return IKResult(
        q=pick(q_lanes),
        pos_err=pick(pos_err),
        dir_err=pick(dir_err),
        within_limits=pick(within),
        collision_free=pick(free),
        self_collision_free=pick(self_free),
        torque_ratio=pick(ratio),
        reached=pick(ok),
    )

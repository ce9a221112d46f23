"""The solver's second stage: `solve_two_stage` (`solve`, then a second, wider solve of the
targets the first one failed), `solve_failures` (that second solve, on the first stage's
program where the settings allow) and the merge of its answers (`stage2_improves`,
`merge_stage2`). Host code: numpy results."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from modarm_jax import program_cache
from modarm_jax.host import pow2_at_least, tree_take
from modarm_jax.ik.config import Boxes, IKConfig, IKParams, IKResult
from modarm_jax.ik.driver import restart_score, solve_on_host, task_error
from modarm_jax.kinematics import Chain

__all__ = ["solve_two_stage", "solve_failures", "merge_stage2", "stage2_improves"]


def stage2_improves(first, second, eps_p, eps_n) -> np.ndarray:
    """Which lanes the second stage's result replaces (host side): those it reached, or where its
    error max(pos_err / eps_p, dir_err / eps_n) is smaller than the first stage's. `first` and
    `second` carry reached, pos_err and dir_err arrays of the same lanes."""

    eps_p, eps_n = np.asarray(eps_p), np.asarray(eps_n)

    def err(r):
        return task_error(np.asarray(r.pos_err), np.asarray(r.dir_err), eps_p, eps_n, np)

    return np.asarray(second.reached) | (err(second) < err(first))


def solve_two_stage(
    chain: Chain,
    target_pos: jax.Array,
    target_dir: jax.Array,
    key: jax.Array,
    boxes: Boxes | None = None,
    config: IKConfig = IKConfig(),  # noqa: B008
    params: IKParams = IKParams(),  # noqa: B008
    payload=0.0,
) -> IKResult:
    """`solve`, then re-solve the failed targets with config.stage2_restarts starts (host-side;
    none when stage2_restarts or stage2_iterations is 0; see solve_failures). Returns
    numpy-backed arrays."""
    k1, k2 = program_cache.split(key)
    res = solve_on_host(chain, target_pos, target_dir, k1, boxes, config, params, payload)
    fail = np.flatnonzero(~np.asarray(res.reached))
    if fail.size == 0 or not config.has_stage2:
        return res

    def inputs(idx):
        return _lanes_inputs(chain, target_pos, target_dir, boxes, payload, fail[idx])

    res2 = solve_failures(inputs, fail.size, k2, config, params, int(np.shape(target_pos)[0]))
    return merge_stage2(res, fail, res2, params)


def merge_stage2(res: IKResult, fail: np.ndarray, res2: IKResult, params: IKParams) -> IKResult:
    """`res` with the lanes `fail` replaced by the second stage's `res2` where it improves
    (stage2_improves); numpy arrays."""
    better = stage2_improves(tree_take(res, fail), res2, params.eps_p, params.eps_n)

    def merge(a, b):
        a = np.array(a)
        a[fail[better]] = np.asarray(b)[better]
        return a

    return jax.tree.map(merge, res, res2)


def _lanes_inputs(chain, target_pos, target_dir, boxes, payload, idx):
    """The chain (per target or shared), targets, boxes and payload of the lanes idx."""
    ch = tree_take(chain, idx) if np.ndim(chain.lower) == 2 else chain
    bx = None
    if boxes is not None:
        bx = tree_take(boxes, idx) if np.ndim(boxes.mask) == 2 else boxes
    pay = np.asarray(payload, np.float32)
    pay = pay if pay.ndim == 0 else pay[idx]
    return ch, np.asarray(target_pos)[idx], np.asarray(target_dir)[idx], bx, pay


def solve_failures(inputs, n: int, key, config: IKConfig, params: IKParams, max_batch: int):
    """The second stage for n failed targets, whose (chain, target_pos, target_dir, boxes,
    payload) for indices idx into 0..n-1 come from inputs(idx); returns an IKResult of n numpy
    rows.

    When stage2_iterations equals iterations and stage2_restarts is a multiple of restarts, it
    runs on the first stage's program, so a small call compiles one program, not two: each
    target becomes k = stage2_restarts / restarts lanes, in batches of a power of two of at
    least stage2_min_batch and at most max_batch (call c: fold_in(key, c)); with stage2_fill,
    the lanes the batches hold beyond n k go to the targets in turn (lane j solves target
    j mod n: none is padding, and a target gets at least k), else they are padding. Per target
    the first reached lane is kept, else the smallest error, preferring lanes inside the
    limits and feasible, as `solve` picks among restarts. Otherwise one batch of n padded to
    a power of two (at least stage2_min_batch) runs stage2_restarts x stage2_iterations."""
    if config.stage2_iterations != config.iterations or config.stage2_restarts % config.restarts:
        m = pow2_at_least(n, config.stage2_min_batch)
        ch, tp, td, bx, pay = inputs(np.concatenate([np.arange(n), np.zeros(m - n, np.int64)]))
        cfg2 = dataclasses.replace(
            config, restarts=config.stage2_restarts, iterations=config.stage2_iterations
        )
        return tree_take(solve_on_host(ch, tp, td, key, bx, cfg2, params, pay), slice(0, n))
    k = config.stage2_restarts // config.restarts
    B = min(max_batch, pow2_at_least(n * k, config.stage2_min_batch))
    size = -(-n * k // B) * B
    if config.stage2_fill:
        lanes, used = np.arange(size) % n, size  # lane j: target j mod n
    else:
        lanes, used = np.repeat(np.arange(n), k), n * k  # k lanes per target, then padding
        lanes = np.concatenate([lanes, np.zeros(size - used, np.int64)])
    parts = []
    for c, s in enumerate(range(0, size, B)):
        ch, tp, td, bx, pay = inputs(lanes[s : s + B])
        r = solve_on_host(ch, tp, td, program_cache.fold_in(key, c), bx, config, params, pay)
        parts.append(r)
    res = jax.tree.map(lambda *xs: np.concatenate(xs)[:used], *parts)
    err = task_error(res.pos_err, res.dir_err, params.eps_p, params.eps_n, np)
    feasible = res.collision_free & res.self_collision_free & (res.torque_ratio <= 1.0)
    score = restart_score(res.reached, err, res.within_limits & feasible, np)
    # per target its lanes in lane order: the first reached, else the first of the best
    order = np.lexsort((np.arange(used), lanes[:used]))
    starts = np.searchsorted(lanes[:used][order], np.arange(n))
    low = np.repeat(np.minimum.reduceat(score[order], starts), np.diff([*starts, used]))
    first = np.minimum.reduceat(np.where(score[order] == low, np.arange(used), used), starts)
    return jax.tree.map(lambda x: x[order[first]], res)

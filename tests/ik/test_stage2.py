"""The second stage (ik.stage2): it fixes first-stage failures; its batches, their spare lanes
and the pick among a target's lanes."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import modarm_jax.ik.stage2 as stage2
from modarm_jax.ik import IKConfig, IKParams, solve_on_host, solve_two_stage

STRICT = IKParams(eps_p=0.01, eps_n=0.01)


def test_two_stage_fixes_first_stage_failures(chain6_spheres):
    ch, p, n = chain6_spheres
    cfg = IKConfig(iterations=12, stage2_iterations=48, stage2_min_batch=64, floor=False)
    k1, _ = jax.random.split(jax.random.key(2))  # the first stage's key in solve_two_stage
    one = solve_on_host(ch, p, n, k1, None, cfg, STRICT)  # the first stage's own program
    two = solve_two_stage(ch, p, n, jax.random.key(2), config=cfg, params=STRICT)
    assert np.mean(one.reached) < 0.95 and np.mean(two.reached) >= 0.98
    assert np.all(np.asarray(two.reached)[np.asarray(one.reached)])


@pytest.mark.parametrize("fill", [True, False])
@pytest.mark.parametrize(("n", "k", "max_batch"), [(5, 3, 16), (40, 2, 64), (3, 4, 8)])
def test_second_stage_batches(monkeypatch, n, k, max_batch, fill):
    """solve_failures on the first stage's program: power-of-two batches; with stage2_fill
    every lane solves a failed target (none is padding) and each gets at least k of them (the
    spare ones in turn: counts differ by at most one), without it exactly k; per target the
    first reached of its lanes wins, else the first of the smallest error."""
    cfg = IKConfig(restarts=2, stage2_restarts=2 * k, stage2_iterations=96, stage2_min_batch=8,
                   stage2_fill=fill)  # fmt: skip
    seen = []

    def fake_solve(ch, tp, td, key, bx, config, params, pay):
        t = np.asarray(tp)[:, 0].astype(int)  # the target index, carried in x
        seen.append(t)
        lane = np.arange(t.size) + 1000 * len(seen)  # a lane id, in call order
        reached = (lane % 3 == 0) & (t % 2 == 0)  # odd targets never reached
        err = 0.5 + 0.01 * (lane % 7)
        z = np.zeros(t.size)
        return stage2.IKResult(q=lane[:, None].astype(np.float32), pos_err=err, dir_err=z,
                               within_limits=z == 0, collision_free=z == 0,
                               self_collision_free=z == 0, torque_ratio=z, reached=reached)  # fmt: skip

    monkeypatch.setattr(stage2, "solve_on_host", fake_solve)

    def inputs(idx):
        tp = np.stack([np.asarray(idx, float), np.zeros(len(idx)), np.zeros(len(idx))], 1)
        return None, tp, tp, None, 0.0

    res = stage2.solve_failures(inputs, n, jax.random.PRNGKey(0), cfg, STRICT, max_batch)
    size = seen[0].size
    assert all(s.size == size for s in seen) and size & (size - 1) == 0 and size <= max_batch
    used = size * len(seen) if fill else n * k
    targets = np.concatenate(seen)[:used]
    lanes = np.concatenate([np.arange(s.size) + 1000 * (c + 1) for c, s in enumerate(seen)])
    counts = np.bincount(targets, minlength=n)
    if fill:
        assert counts.min() >= k and counts.max() - counts.min() <= 1
    else:
        assert (counts == k).all() and len(seen) == -(-n * k // size)
    for t in range(n):
        mine = lanes[:used][targets == t]
        hit = mine[mine % 3 == 0] if t % 2 == 0 else mine[:0]
        want = hit[0] if hit.size else mine[np.argmin(0.5 + 0.01 * (mine % 7))]
        assert res.q[t, 0] == want and bool(res.reached[t]) == bool(hit.size)

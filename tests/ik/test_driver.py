"""solve and solve_two_stage: FK targets reached, unreachable ones never, no NaN at
singularities or without joints, no recompilation, the second stage fixes failures."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.compile_cache import count_compilations
from modarm_jax.ik import IKConfig, IKParams, solve, solve_on_host, solve_two_stage
from modarm_jax.kinematics import fk, reference_6dof, serial_chain

B = 1024  # one batch shape for the 15-slot solver tests, so they share one compilation
STRICT = IKParams(eps_p=0.01, eps_n=0.01)


@pytest.fixture(scope="module")
def chain15():
    return reference_6dof()


@pytest.fixture(scope="module")
def targets15(chain15, fk_targets):
    return fk_targets(chain15, B, seed=0)


@pytest.fixture(scope="module")
def solved15(chain15, targets15):
    p, n, _ = targets15
    return solve(chain15, p, n, jax.random.key(0))


def test_fk_targets_reached(chain15, targets15, solved15, task_err):
    p, n, _ = targets15
    r = solved15
    assert r.q.shape == (B, 15) and r.reached.shape == (B,)
    assert float(np.mean(r.reached)) >= 0.99
    assert np.all(np.asarray(r.q)[:, 6:] == 0.0)  # inactive slots stay exactly 0
    qq = np.asarray(r.q)
    within = np.all((qq >= chain15.lower - 1e-6) & (qq <= chain15.upper + 1e-6), axis=1)
    e, d = task_err(chain15, qq, p, n)
    ok = within & (e <= 0.1 + 1e-5) & (d <= 0.1 + 1e-5)
    assert np.array_equal(ok[np.asarray(r.reached)], np.ones(int(np.sum(r.reached)), bool))
    strict = solve(chain15, p, n, jax.random.key(1), params=STRICT)
    rate = float(np.mean(strict.reached))
    print(f"\nreference_6dof() FK targets reached at 1 cm / 0.01: {rate:.4f}")
    assert rate >= 0.98


def test_two_stage_fixes_first_stage_failures(chain6_spheres):
    ch, p, n = chain6_spheres
    cfg = IKConfig(iterations=12, stage2_iterations=48, stage2_min_batch=64, floor=False)
    k1, _ = jax.random.split(jax.random.key(2))  # the first stage's key in solve_two_stage
    one = solve_on_host(ch, p, n, k1, None, cfg, STRICT)  # the first stage's own program
    two = solve_two_stage(ch, p, n, jax.random.key(2), config=cfg, params=STRICT)
    assert np.mean(one.reached) < 0.95 and np.mean(two.reached) >= 0.98
    assert np.all(np.asarray(two.reached)[np.asarray(one.reached)])


def test_no_recompilation_on_second_call(chain15, targets15, solved15):
    """Other targets, key and numeric parameters, given by keyword: the same program."""
    p, n, _ = targets15
    key = jax.random.key(7)
    with count_compilations() as names:
        r = solve(chain15, p + 0.01, n, key, params=IKParams(damping=3e-3))
        r.q.block_until_ready()
    assert not [x for x in names if "solve" in x], names


def test_unreachable_never_reached(chain15):
    p = np.tile([3.0, 0.0, 0.5], (B, 1)) * np.linspace(1.0, 2.0, B)[:, None]
    n = np.tile([0.0, 0.0, 1.0], (B, 1))
    r = solve(chain15, p, n, jax.random.key(3))
    assert not np.any(r.reached) and np.all(np.asarray(r.pos_err) > 1.0)
    assert np.all(np.isfinite(np.asarray(r.q)))


def test_singular_and_zero_joint_chains_never_nan(chain15):
    # straight-up stretched pose: the singular configuration q = 0
    p0, R0 = fk(chain15, jnp.zeros(15))
    p = np.tile(np.asarray(p0), (B, 1))
    n = np.tile(np.asarray(R0[:, 2]), (B, 1))
    r = solve(chain15, p, n, jax.random.key(4))
    assert np.all(np.isfinite(np.asarray(r.q))) and np.mean(r.reached) > 0.9
    # no joints at all: the tool is fixed, the result is the FK check
    fixed = serial_chain([], [], [], tool_offset=(0.1, 0.0, 0.5))
    p[: B // 2] = [0.1, 0.0, 0.5]
    p[B // 2 :] = [0.5, 0.0, 0.5]
    n[:] = [0.0, 0.0, 1.0]
    r = solve(fixed, p, n, jax.random.key(5))
    assert np.all(np.asarray(r.q) == 0.0)
    assert np.all(np.asarray(r.reached)[: B // 2]) and not np.any(np.asarray(r.reached)[B // 2 :])
    assert np.all(np.isfinite(np.asarray(r.pos_err)))


@pytest.mark.parametrize("fill", [True, False])
@pytest.mark.parametrize(("n", "k", "max_batch"), [(5, 3, 16), (40, 2, 64), (3, 4, 8)])
def test_second_stage_batches(monkeypatch, n, k, max_batch, fill):
    """solve_failures on the first stage's program: power-of-two batches; with stage2_fill
    every lane solves a failed target (none is padding) and each gets at least k of them (the
    spare ones in turn: counts differ by at most one), without it exactly k; per target the
    first reached of its lanes wins, else the first of the smallest error."""
    import modarm_jax.ik.driver as driver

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
        return driver.IKResult(q=lane[:, None].astype(np.float32), pos_err=err, dir_err=z,
                               within_limits=z == 0, collision_free=z == 0,
                               self_collision_free=z == 0, torque_ratio=z, reached=reached)  # fmt: skip

    monkeypatch.setattr(driver, "solve_on_host", fake_solve)

    def inputs(idx):
        tp = np.stack([np.asarray(idx, float), np.zeros(len(idx)), np.zeros(len(idx))], 1)
        return None, tp, tp, None, 0.0

    res = driver.solve_failures(inputs, n, jax.random.PRNGKey(0), cfg, STRICT, max_batch)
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

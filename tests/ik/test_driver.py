"""solve: FK targets reached, unreachable ones never, no NaN at singularities or without
joints, no recompilation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.compile_cache import count_compilations
from modarm_jax.ik import IKParams, solve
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


def test_reported_lanes_fall_back_to_where_they_passed():
    """The in-loop physical path's report (ik.driver._reported): a settled lane (passed within
    ik.driver.SETTLE of the tolerances) and a lane that passed a checkpoint but whose final
    iterate fails (tolerance, limits, self-collision, floor or torque) are reported as they
    were when they passed; every other lane as it ended."""
    from modarm_jax.ik.driver import _reported

    prm = IKParams(eps_p=0.1, eps_n=0.1)
    # lanes: 0 settled (its final iterate fine), 1 passed + final self-collides, 2 passed +
    # final over torque, 3 passed + final off the tolerance, 4 passed + final fine, 5 never
    # passed (final fails), 6 passed + final below the floor
    f = jnp.float32
    Q = jnp.arange(7, dtype=f)[None, None, :] * jnp.ones((2, 1, 1), f)  # [S=2, R=1, B=7]
    pe2 = jnp.asarray([[1e-4, 0.0, 0.0, 0.5, 1e-4, 0.5, 0.0]], f)
    dir_err = jnp.zeros((1, 7), f)
    within = jnp.ones((1, 7), f)
    free = jnp.asarray([[True, False, True, True, True, False, True]])
    ground = jnp.asarray([[True, True, True, True, True, True, False]])
    ratio = jnp.asarray([[0.1, 0.1, 2.0, 0.1, 0.2, 0.1, 0.1]], f)
    Qp = -1.0 - Q
    pe2p = jnp.asarray([[1e-5, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3]], f)  # tight: < (0.1 eps_p)^2
    dir_p = jnp.full((1, 7), 2e-3, f)
    ratio_p = jnp.full((1, 7), 0.5, f)
    passed = jnp.asarray([[True, True, True, True, True, False, True]])
    final = (Q, pe2, dir_err, within, free, ground, ratio)
    out = _reported(final, (Qp, pe2p, dir_p, ratio_p), passed, prm)
    use = np.asarray([True, True, True, True, False, False, True])
    q, e2, de, wi, fr, gr, ra = (np.asarray(x) for x in out)
    np.testing.assert_array_equal(q, np.where(use, np.asarray(Qp), np.asarray(Q)))
    np.testing.assert_array_equal(e2[0], np.where(use, np.asarray(pe2p), np.asarray(pe2))[0])
    np.testing.assert_array_equal(de[0], np.where(use, 2e-3, 0.0).astype(np.float32))
    np.testing.assert_array_equal(fr[0], use | np.asarray(free)[0])
    np.testing.assert_array_equal(gr[0], use | np.asarray(ground)[0])
    np.testing.assert_array_equal(
        ra[0], np.where(use, 0.5, np.asarray(ratio)[0]).astype(np.float32)
    )
    np.testing.assert_array_equal(wi[0], np.ones(7, np.float32))

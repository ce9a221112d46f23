"""Property tests of the readable kinematics against numpy float64 and finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.kinematics import fk, frames, jacobian, reference_6dof, sphere_centres

AXES = [(0, 0, 1), (0, 1, 0), (0, 1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1)]
OFFSETS = [(0, 0, 0), (0, 0, 0.3), (0, 0, 0.4), (0, 0, 0.35), (0, 0, 0.1), (0, 0, 0.1)]
TOOL = (0, 0, 0.08)


def _rodrigues(axis, q):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(q) * K + (1 - np.cos(q)) * K @ K


def _T(R=None, p=(0, 0, 0)):
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = p
    return T


def numpy_fk_6dof(q):
    """Plain float64 product of 4x4 transforms with the original (un-normalised) joint axes."""
    T = np.eye(4)
    for a, o, qk in zip(AXES, OFFSETS, q, strict=True):
        T = T @ _T(p=o) @ _T(_rodrigues(a, qk))
    return T @ _T(p=TOOL)


@pytest.fixture(scope="module")
def chain6():
    return reference_6dof(6)


@pytest.fixture(scope="module")
def fns():
    return {
        "fk": jax.jit(jax.vmap(fk, in_axes=(None, 0))),
        "jac": jax.jit(jax.vmap(jacobian, in_axes=(None, 0))),
    }


def _random_q(chain, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(chain.lower, chain.upper, size=(n, chain.lower.shape[0]))


def test_fk_matches_numpy_product(chain6, fns):
    q = _random_q(chain6, 64)
    p, R = fns["fk"](chain6, jnp.asarray(q, jnp.float32))
    for i in range(len(q)):
        T = numpy_fk_6dof(q[i])
        np.testing.assert_allclose(p[i], T[:3, 3], atol=2e-6)
        np.testing.assert_allclose(R[i], T[:3, :3], atol=2e-6)


def test_padded_chain_equals_short_chain(fns):
    short, padded = reference_6dof(6), reference_6dof(15)
    q = _random_q(short, 32, seed=1)
    qp = np.concatenate([q, np.zeros((len(q), 9))], axis=1)
    p6, R6 = fns["fk"](short, jnp.asarray(q, jnp.float32))
    p15, R15 = fns["fk"](padded, jnp.asarray(qp, jnp.float32))
    np.testing.assert_allclose(p6, p15, atol=1e-6)
    np.testing.assert_allclose(R6, R15, atol=1e-6)
    J6 = fns["jac"](short, jnp.asarray(q, jnp.float32))
    J15 = fns["jac"](padded, jnp.asarray(qp, jnp.float32))
    np.testing.assert_allclose(J6, J15[:, :, :6], atol=1e-6)
    assert np.all(np.asarray(J15[:, :, 6:]) == 0.0)


def test_jacobian_matches_finite_differences(chain6):
    chain = jax.tree.map(lambda x: np.asarray(x), chain6)
    q = _random_q(chain6, 8, seed=2)
    with jax.enable_x64(True):
        ch64 = jax.tree.map(jnp.asarray, chain)
        fk_jit = jax.jit(fk)
        jac = jax.jit(jacobian)
        h = 1e-6
        for qi in q:
            J = np.asarray(jac(ch64, jnp.asarray(qi)))
            for k in range(len(qi)):
                dq = np.zeros_like(qi)
                dq[k] = h
                p1, R1 = fk_jit(ch64, jnp.asarray(qi + dq))
                p0, R0 = fk_jit(ch64, jnp.asarray(qi - dq))
                v = (np.asarray(p1) - np.asarray(p0)) / (2 * h)
                W = (np.asarray(R1) - np.asarray(R0)) / (2 * h) @ np.asarray(fk_jit(ch64, qi)[1]).T
                w = np.array([W[2, 1], W[0, 2], W[1, 0]])
                np.testing.assert_allclose(J[:3, k], v, atol=1e-6)
                np.testing.assert_allclose(J[3:, k], w, atol=1e-6)


def test_frames_and_spheres(chain6):
    q = jnp.asarray(_random_q(chain6, 1, seed=3)[0], jnp.float32)
    R, p = frames(chain6, q)
    assert R.shape == (7, 3, 3) and p.shape == (7, 3)
    np.testing.assert_allclose(R[0], np.eye(3), atol=1e-7)
    pt, Rt = fk(chain6, q)
    np.testing.assert_allclose(pt, p[-1] + R[-1] @ np.asarray(chain6.tool_pos), atol=1e-6)
    slot = np.zeros(chain6.sphere_slot.shape, np.int32)
    slot[:7] = np.arange(7)
    sp = np.zeros(chain6.sphere_pos.shape)
    sp[:7] = [0.01, 0.02, 0.03]
    ch = chain6.replace(sphere_slot=slot, sphere_pos=sp)
    c = sphere_centres(ch, q)
    want = np.einsum("kij,j->ki", np.asarray(R), np.array([0.01, 0.02, 0.03])) + np.asarray(p)
    np.testing.assert_allclose(c[:7], want, atol=1e-6)


def test_batched_equals_one_by_one_and_jit_equals_nojit(chain6, fns):
    q = jnp.asarray(_random_q(chain6, 4, seed=4), jnp.float32)
    pb, Rb = fns["fk"](chain6, q)
    for i in range(4):
        with jax.disable_jit():
            p, R = fk(chain6, q[i])
        np.testing.assert_allclose(pb[i], p, atol=1e-6)
        np.testing.assert_allclose(Rb[i], R, atol=1e-6)

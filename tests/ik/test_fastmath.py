"""The fast-math helpers of the IK kernel: stated error bounds and exact identities."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax.ik import SINCOS_MAX_ERR, fused_outputs, recip, rsqrt, sincos, wrap_angle


def test_sincos_within_stated_error():
    x = np.linspace(-100, 100, 2_000_001, dtype=np.float32)
    s, c = jax.jit(sincos)(x)
    x64 = x.astype(np.float64)
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(x64))) <= SINCOS_MAX_ERR
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(x64))) <= SINCOS_MAX_ERR


def test_recip_rsqrt_wrap_and_fused_outputs():
    x = np.geomspace(1e-30, 1e30, 100_001).astype(np.float32)
    r = np.asarray(jax.jit(recip)(x), np.float64)
    assert np.max(np.abs(r * x - 1)) < 1e-6
    rs = np.asarray(jax.jit(rsqrt)(x), np.float64)
    assert np.max(np.abs(rs * np.sqrt(x.astype(np.float64)) - 1)) < 1e-6
    q = np.linspace(-20, 20, 10001, dtype=np.float32)
    w = np.asarray(wrap_angle(q, 0.5))
    assert np.all((w >= 0.5 - np.pi - 1e-5) & (w < 0.5 + np.pi + 1e-5))
    np.testing.assert_allclose(np.sin(w), np.sin(q), atol=1e-5)
    a, b = jnp.arange(5.0) - 2, -jnp.arange(5.0)
    fa, fb = jax.jit(fused_outputs)(a, b)
    assert np.array_equal(fa, a) and np.array_equal(fb, b)

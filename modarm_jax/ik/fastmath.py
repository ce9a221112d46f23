"""Performance tricks for small batched kernels on XLA:CPU, kept in one place.

XLA on CPU charges per fused kernel far more than per FLOP for the tiny per-lane programs of the
IK solver. Each helper here exists because the plain jnp
equivalent either is slow per element (``jnp.sin``/``jnp.cos``) or makes XLA split one loop
iteration into many fusions (``lax.rsqrt``/divide feeding several consumers, several outputs
each recomputing the shared forward kinematics). Every helper is elementwise, float32-exact to
the bound stated in its docstring, and has a test in tests/ik/test_fastmath.py.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

__all__ = ["sincos", "recip", "rsqrt", "wrap_angle", "fused_outputs", "SINCOS_MAX_ERR"]

# pi/2 split in two float32 parts (Cody-Waite): PIO2_HI is pi/2 rounded to float32 and PIO2_LO
# the rest, so x - j*PIO2_HI is exact for the |j| used here and the reduction error is ~|j|*1e-15.
_PIO2_HI = float(np.float32(np.pi / 2))
_PIO2_LO = float(np.pi / 2 - np.float64(np.float32(np.pi / 2)))
_TWO_OVER_PI = float(2 / np.pi)
# Minimax coefficients on [-pi/4, pi/4] (Cephes sinf/cosf).
_S1, _S2, _S3 = -1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4
_C1, _C2, _C3 = 4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5

SINCOS_MAX_ERR = 1e-6  # absolute error bound of sincos for |x| <= 100 (tested)


def sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(sin x, cos x) by quadrant range reduction and two short polynomials; ~25 flops, fusible.

    x is reduced to r = x - j*pi/2 in [-pi/4, pi/4] (j = nearest integer of 2x/pi, two-part
    Cody-Waite constant), sin r and cos r are degree-7/8 minimax polynomials (Cephes sinf/cosf,
    about 1 ulp on that interval), and the quadrant j mod 4 swaps and negates them. Absolute
    error <= SINCOS_MAX_ERR (measured ~2e-7 for sin, ~6e-7 for cos, float32) for |x| <= 100 [rad];
    the solver only calls it on angles wrapped to within 2*pi of a joint's mid-range. ``jnp.sin``
    is about 30x slower per element on XLA:CPU.
    """
    j = jnp.floor(x * _TWO_OVER_PI + 0.5)
    r = (x - j * _PIO2_HI) - j * _PIO2_LO
    r2 = r * r
    s = r + r * r2 * (_S1 + r2 * (_S2 + r2 * _S3))
    c = 1.0 - 0.5 * r2 + r2 * r2 * (_C1 + r2 * (_C2 + r2 * _C3))
    quadrant = j - 4.0 * jnp.floor(j * 0.25)  # j mod 4 in {0, 1, 2, 3}, as float
    swap = (quadrant == 1.0) | (quadrant == 3.0)
    sin_sign = jnp.where(quadrant >= 2.0, -1.0, 1.0)
    cos_sign = jnp.where((quadrant == 1.0) | (quadrant == 2.0), -1.0, 1.0)
    return sin_sign * jnp.where(swap, c, s), cos_sign * jnp.where(swap, s, c)


def _bits(x: jax.Array) -> jax.Array:
    return lax.bitcast_convert_type(x.astype(jnp.float32), jnp.int32)


def _from_bits(i: jax.Array) -> jax.Array:
    return lax.bitcast_convert_type(i, jnp.float32)


def recip(x: jax.Array) -> jax.Array:
    """1/x for float32 x > 0 without a divide: bit-trick seed and three Newton steps.

    Seed y0 = bits^-1(0x7EF311C3 - bits(x)) has relative error < 12.5%; each Newton step
    y <- y (2 - x y) squares it, so three steps give < 3e-7 (float32 rounding dominates). Valid for
    normal positive x (1e-37 < x < 1e37); the solver feeds it pivots floored at a tiny positive
    value. A real divide (or ``lax.rsqrt``) whose result feeds several consumers made XLA:CPU
    split the fused iteration into several kernels.
    """
    y = _from_bits(jnp.int32(0x7EF311C3) - _bits(x))
    for _ in range(3):
        y = y * (2.0 - x * y)
    return y


def rsqrt(x: jax.Array) -> jax.Array:
    """1/sqrt(x) for float32 x > 0 without rsqrt: the 0x5F3759DF seed and three Newton steps.

    Seed relative error < 3.5e-3; y <- y (1.5 - 0.5 x y^2) roughly squares it, so three steps
    reach float32 rounding (< 3e-7 relative). Valid for normal positive x.
    """
    y = _from_bits(jnp.int32(0x5F3759DF) - (_bits(x) >> 1))
    for _ in range(3):
        y = y * (1.5 - 0.5 * x * y * y)
    return y


def wrap_angle(q: jax.Array, centre: jax.Array | float = 0.0) -> jax.Array:
    """q shifted by a multiple of 2*pi into [centre - pi, centre + pi) [rad]; exact for q=centre.

    Uses floor (a cheap fusible elementwise op), not ``jnp.round`` (round-half-even) or ``%``.
    """
    two_pi = 2.0 * np.pi
    return q - two_pi * jnp.floor((q - centre) * (1.0 / two_pi) + 0.5)


def fused_outputs(*xs: jax.Array) -> tuple[jax.Array, ...]:
    """Return xs unchanged (bit-exact), emitted as the outputs of ONE variadic ``lax.reduce``.

    XLA:CPU otherwise tends to give each output of a loop body its own fusion, each recomputing
    the shared forward kinematics, or to materialise the intermediates between several kernels.
    Broadcasting every x to a dummy leading axis of size 2 and reducing that axis with ``max``
    (an exact identity: max(x, x) = x) makes all of them roots of a single multi-output reduce
    fusion into which the whole iteration is fused; on the reference CPU this alone gave ~8x.
    All xs must share one shape (dtypes may differ: floats, integers, bool).
    """
    shape = xs[0].shape
    ops = tuple(jnp.broadcast_to(x, (2,) + shape) for x in xs)

    def lowest(dt):
        if jnp.issubdtype(dt, jnp.floating):
            return -jnp.inf
        return False if dt == jnp.bool_ else jnp.iinfo(dt).min

    inits = tuple(jnp.array(lowest(x.dtype), x.dtype) for x in xs)

    def reducer(a, b):
        return tuple(jnp.maximum(u, v) for u, v in zip(a, b, strict=True))

    return tuple(lax.reduce(ops, inits, reducer, (0,)))

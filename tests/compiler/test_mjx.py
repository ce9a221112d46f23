"""MJX kinematics on the template model, batched over designs, equals the unrolled FK."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.compiler import compile_chain, mjx_tool_pose, template_mjx_model
from modarm_jax.kinematics import fk, stack_chains

SLOTS = 6  # small template keeps the MJX compile short


@pytest.mark.slow  # MJX kinematics compile (~18 s)
def test_mjx_kinematics_matches_unrolled_fk(designs):
    chains = stack_chains([compile_chain(d, num_slots=SLOTS) for d in designs])
    mx = template_mjx_model(SLOTS)
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.uniform(-2, 2, (len(designs), SLOTS)), jnp.float32)
    p_mjx, R_mjx = jax.jit(jax.vmap(lambda c, qq: mjx_tool_pose(mx, c, qq)))(chains, q)
    p_fk, R_fk = jax.vmap(fk)(chains, q)
    np.testing.assert_allclose(p_mjx, p_fk, atol=1e-5)
    np.testing.assert_allclose(R_mjx, R_fk, atol=1e-5)

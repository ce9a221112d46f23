"""Module tables and the jittable assembly from module indices: it equals the compiler's
template chain (the two routes from a design to its chain agree)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_designs

from modarm_jax.compiler import compile_chain
from modarm_jax.kinematics import (
    assemble_chain,
    design_indices,
    fk,
    module_tables,
    sphere_centres,
)


def _f32(ch):
    return jax.tree.map(
        lambda x: (
            jnp.asarray(x, jnp.float32) if np.asarray(x).dtype.kind == "f" else jnp.asarray(x)
        ),
        ch,
    )


@pytest.mark.parametrize("which", ["library", "tiny_library"])
def test_assemble_chain_equals_compile_chain(which, request):
    lib = request.getfixturevalue(which)
    tables = module_tables(lib)
    rng = np.random.default_rng(0)
    designs = random_designs(lib, rng, 5, max_len=12)
    idx = jnp.asarray(np.stack([design_indices(lib, d.names) for d in designs]))
    chains = jax.jit(jax.vmap(assemble_chain, in_axes=(None, 0)))(tables, idx)
    fk_jit = jax.jit(fk)
    spheres = jax.jit(sphere_centres)
    for b, d in enumerate(designs):
        ch_a = jax.tree.map(lambda x: x[b], chains)  # noqa: B023
        ch_c = _f32(compile_chain(d))
        assert int(ch_a.num_joints) == d.num_joints
        assert float(ch_a.mass) == pytest.approx(d.mass, rel=1e-6)
        q = rng.uniform(-1.5, 1.5, d.num_joints)
        q_a = np.zeros(ch_a.num_slots)
        q_a[np.asarray(ch_a.active)] = q
        q_c = np.zeros(15)
        q_c[: d.num_joints] = q
        pa, Ra = fk_jit(ch_a, jnp.asarray(q_a, jnp.float32))
        pc, Rc = fk_jit(ch_c, jnp.asarray(q_c, jnp.float32))
        np.testing.assert_allclose(pa, pc, atol=2e-6)
        np.testing.assert_allclose(Ra, Rc, atol=2e-6)
        sa = np.asarray(spheres(ch_a, jnp.asarray(q_a, jnp.float32)))[
            np.asarray(ch_a.sphere_radius) > 0
        ]
        sc = np.asarray(spheres(ch_c, jnp.asarray(q_c, jnp.float32)))[
            np.asarray(ch_c.sphere_radius) > 0
        ]
        assert sa.shape == sc.shape
        np.testing.assert_allclose(np.sort(sa, axis=0), np.sort(sc, axis=0), atol=2e-6)


def test_padding_slots_are_identities(library):
    tables = module_tables(library)
    idx = jnp.asarray(design_indices(library, ["base_flange", "shoulder", "gripper"]))
    ch = assemble_chain(tables, idx)
    assert int(ch.num_joints) == 1 and ch.num_slots == 15
    # slot 3 (first empty module) carries the gripper's in->tool offset, the rest are identities
    np.testing.assert_allclose(ch.pos[3], library["gripper"].T_seg_out[:3, 3], atol=1e-7)
    np.testing.assert_allclose(ch.rot[4:], np.tile(np.eye(3), (11, 1, 1)), atol=1e-7)
    np.testing.assert_allclose(ch.pos[4:], 0)
    assert not np.asarray(ch.active)[3:].any()
    np.testing.assert_allclose(ch.tool_rot, np.eye(3))

"""The template (slot) model and the padded chain read from it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from modarm_jax.compiler import compile_chain, template_mjcf
from modarm_jax.kinematics import fk


def test_chain_from_template_model(library):
    design = library.design(
        ["base_pedestal", "shoulder", "bend_90", "elbow", "link_350", "wrist", "gripper"]
    )
    ch = compile_chain(design)
    assert ch.num_joints == 3 and ch.active.sum() == 3
    assert not ch.active[3:].any()
    np.testing.assert_allclose(ch.rot[3:], np.tile(np.eye(3), (12, 1, 1)))
    np.testing.assert_allclose(ch.pos[3:], 0)
    assert ch.mass == pytest.approx(design.mass)
    assert (ch.sphere_radius > 0).sum() > 10
    assert set(np.unique(ch.sphere_slot[ch.sphere_radius > 0])) <= set(range(4))


def test_unrolled_fk_matches_mujoco_c_on_template(designs):
    for d in designs:
        ch = compile_chain(d)
        m = mujoco.MjModel.from_xml_string(template_mjcf(d))
        data = mujoco.MjData(m)
        rng = np.random.default_rng(1)
        q = np.zeros(15)
        q[: d.num_joints] = rng.uniform(-1, 1, d.num_joints)
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        p, R = fk(jax.tree.map(jnp.asarray, ch), jnp.asarray(q, jnp.float32))
        np.testing.assert_allclose(p, data.site_xpos[0], atol=1e-5)
        np.testing.assert_allclose(R, data.site_xmat[0].reshape(3, 3), atol=1e-5)

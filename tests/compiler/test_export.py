"""The public conveniences from a library and module names: chain, FK and exported files."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import KNOWN, mujoco_fk

from modarm_jax.compiler import (
    design_chain,
    design_mjcf,
    export_mjcf,
    export_urdf,
    forward_kinematics,
    urdf_string,
)
from modarm_jax.errors import DesignError


def test_forward_kinematics_matches_mujoco_and_batches(tiny_library):
    d = tiny_library.design(KNOWN)
    q = np.random.default_rng(0).uniform(-1, 1, (2, 3, d.num_joints))
    p, n = forward_kinematics(tiny_library, KNOWN, q)
    assert p.shape == n.shape == (2, 3, 3)
    for i, j in np.ndindex(2, 3):
        p_ref, n_ref = mujoco_fk(tiny_library, KNOWN, q[i, j])
        np.testing.assert_allclose(p[i, j], p_ref, atol=1e-5)
        np.testing.assert_allclose(n[i, j], n_ref, atol=1e-5)
    with pytest.raises(DesignError):
        forward_kinematics(tiny_library, KNOWN, np.zeros(d.num_joints + 1))


def test_design_chain_is_float32(tiny_library):
    ch = design_chain(tiny_library, KNOWN)
    assert ch.rot.dtype == jnp.float32 and ch.sphere_slot.dtype == jnp.int32


def test_exports_write_the_design_files(tiny_library, tmp_path):
    d = tiny_library.design(KNOWN)
    assert export_mjcf(tiny_library, KNOWN, tmp_path / "a.xml").read_text() == design_mjcf(d)
    assert export_urdf(tiny_library, KNOWN, tmp_path / "a.urdf").read_text() == urdf_string(d)

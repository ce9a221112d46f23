"""Full MJCF of designs and modules agrees with chaining the module URDFs."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from helpers import random_designs

from modarm_jax.compiler import design_mjcf, module_mjcf, template_mjcf


def mujoco_tool_pose(xml, q, nq=None):
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[: len(q)] = q
    mujoco.mj_kinematics(m, d)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool")
    return m, d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()


@pytest.mark.parametrize("which", ["tiny_library", "library"])
def test_mjcf_tool_pose_equals_chained_urdf(which, request, yourdfpy_tool_pose):
    lib = request.getfixturevalue(which)
    rng = np.random.default_rng(0)
    for design in random_designs(lib, rng, 6):
        lo = np.array([j.lower for m in design.modules for j in m.joints])
        hi = np.array([j.upper for m in design.modules for j in m.joints])
        q = rng.uniform(lo, hi)
        T_ref = yourdfpy_tool_pose(design, q)
        model, p, R = mujoco_tool_pose(design_mjcf(design), q)
        assert model.nq == design.num_joints
        np.testing.assert_allclose(p, T_ref[:3, 3], atol=1e-6)
        np.testing.assert_allclose(R, T_ref[:3, :3], atol=1e-6)
        # masses: MJCF bodies sum to the modules' masses
        assert model.body_mass.sum() == pytest.approx(design.mass, rel=1e-9)
        # template (slot) model: same pose with normalised axes and padded slots
        _, p2, R2 = mujoco_tool_pose(template_mjcf(design), q)
        np.testing.assert_allclose(p2, T_ref[:3, 3], atol=1e-6)
        np.testing.assert_allclose(R2[:, 2], T_ref[:3, 2], atol=1e-6)


def test_mjcf_joint_ranges_axes_and_order(library):
    design = library.design(
        ["base_flange", "shoulder", "bend_90", "elbow", "link_200", "wrist", "gripper"]
    )
    m = mujoco.MjModel.from_xml_string(design_mjcf(design))
    expected = [(mod.name, j) for mod in design.modules for j in mod.joints]
    assert m.njnt == len(expected) == 3
    for k, (mod_name, j) in enumerate(expected):
        assert mod_name in m.joint(k).name
        np.testing.assert_allclose(m.jnt_range[k], [j.lower, j.upper])
        np.testing.assert_allclose(m.jnt_axis[k], j.axis / np.linalg.norm(j.axis), atol=1e-12)
    assert m.ngeom > 0 and mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool") >= 0


def test_module_mjcf_loads_with_correct_mass(library):
    for mod in library.modules:
        m = mujoco.MjModel.from_xml_string(module_mjcf(mod))
        assert m.body_mass.sum() == pytest.approx(mod.mass, rel=1e-9)
        assert m.njnt == mod.num_joints

"""The exported one-file URDF loads with yourdfpy and agrees with chaining the module URDFs."""

from __future__ import annotations

import numpy as np
import pytest
import yourdfpy
from helpers import random_designs

from modarm_jax.compiler import write_urdf


def test_exported_urdf_loads_and_agrees(library, tmp_path, yourdfpy_tool_pose):
    rng = np.random.default_rng(1)
    for design in random_designs(library, rng, 3):
        path = write_urdf(design, tmp_path / "arm.urdf")
        u = yourdfpy.URDF.load(str(path), load_meshes=False, build_collision_scene_graph=False)
        assert len(u.actuated_joint_names) == design.num_joints
        q = rng.uniform(-1, 1, design.num_joints)
        u.update_cfg(q)
        T = u.get_transform(frame_to="tool", frame_from="world")
        T_ref = yourdfpy_tool_pose(design, q)
        np.testing.assert_allclose(T, T_ref, atol=1e-6)
        mass = sum(lk.inertial.mass for lk in u.robot.links if lk.inertial is not None)
        assert mass == pytest.approx(design.mass, rel=1e-9)

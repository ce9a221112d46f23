"""Fixtures of the compiler tests: two designs of the bundled library and an independent
world->tool reference that chains the module URDFs with yourdfpy."""

from __future__ import annotations

import numpy as np
import pytest
import yourdfpy

DESIGNS = [
    ["base_flange", "shoulder", "bend_90", "elbow", "link_350", "bend_90", "elbow", "wrist", "gripper"],
    ["base_pedestal", "shoulder", "t_connector", "elbow", "link_200", "offset_connector", "wrist",
     "gripper"],
]  # fmt: skip


@pytest.fixture(scope="module")
def designs(library):
    return [library.design(d) for d in DESIGNS]


def _yourdfpy_tool_pose(design, q):
    """World->tool by chaining each module's URDF transforms with yourdfpy (independent path)."""
    T = np.eye(4)
    k = 0
    for m in design.modules:
        u = yourdfpy.URDF.load(str(m.path), load_meshes=False, build_collision_scene_graph=False)
        cfg = {}
        for j in m.joints:
            cfg[j.name] = q[k]
            k += 1
        if u.actuated_joint_names:
            u.update_cfg({n: cfg.get(n, 0.0) for n in u.actuated_joint_names})
        end = "tool" if m.end_effector else "interface_out"
        T = T @ u.get_transform(frame_to=end, frame_from=u.base_link)
    return T


@pytest.fixture(scope="session")
def yourdfpy_tool_pose():
    """The function (design, q) -> 4x4 world->tool pose from the module URDFs."""
    return _yourdfpy_tool_pose

"""What is made of a search result: URDF and MJCF exports that agree, target renderings."""

from __future__ import annotations

import mujoco
import numpy as np
import yourdfpy

from modarm_jax.compiler import write_mjcf, write_urdf


def test_exported_urdf_and_mjcf_agree_on_the_tool_pose(exhaustive, tiny_library, tmp_path):
    design = tiny_library.design(exhaustive.design)
    m = mujoco.MjModel.from_xml_path(str(write_mjcf(design, tmp_path / "arm.xml")))
    u = yourdfpy.URDF.load(str(write_urdf(design, tmp_path / "arm.urdf")), load_meshes=False,
                           build_collision_scene_graph=False)  # fmt: skip
    d = mujoco.MjData(m)
    for q in exhaustive.q:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        u.update_cfg(q)
        T = u.get_transform(frame_to="tool", frame_from="world")
        np.testing.assert_allclose(T[:3, 3], d.site_xpos[0], atol=1e-6)
        np.testing.assert_allclose(T[:3, :3], d.site_xmat[0].reshape(3, 3), atol=1e-6)


def test_render_falls_back_to_matplotlib_without_gl(exhaustive, tiny_library, tasks, tmp_path,
                                                    monkeypatch):  # fmt: skip
    from modarm_jax.compiler import render_targets

    monkeypatch.setenv("MUJOCO_GL", "disable")
    info = render_targets(tiny_library.design(exhaustive.design), tasks, exhaustive.q, tmp_path)
    assert info.backend == "matplotlib" and "disabled" in info.note
    assert [p.name for p in info.paths] == ["target_0.png", "target_1.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in info.paths)

"""Rendering helpers that need no GL: the PNG writer, the scene MJCF and the backend list."""

from __future__ import annotations

import struct

import mujoco
import numpy as np
from helpers import KNOWN

from modarm_jax.compiler import gl_backends, scene_mjcf, write_png


def test_write_png_header(tmp_path):
    write_png(tmp_path / "a.png", np.zeros((5, 7, 3), np.uint8))
    data = (tmp_path / "a.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", data[16:24]) == (7, 5)


def test_scene_mjcf_loads_with_target_and_obstacles(tiny_library):
    d = tiny_library.design(KNOWN)
    boxes = np.array([[[0.3, 0.3, 0.0], [0.5, 0.5, 0.2]]])
    m = mujoco.MjModel.from_xml_string(
        scene_mjcf(d, np.zeros(d.num_joints), [0.3, 0.0, 0.4], [0, 0, -1], boxes)
    )
    for name in ("floor", "target", "target_dir", "tool_axis", "obstacle000"):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name) >= 0


def test_gl_backends_follow_mujoco_gl(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "disable")
    assert gl_backends() == []
    monkeypatch.setenv("MUJOCO_GL", "OSMesa")
    assert gl_backends() == ["osmesa"]

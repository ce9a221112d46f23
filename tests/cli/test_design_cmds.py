"""`modarm check` (the table and its JSON) and `modarm export` (loadable MJCF and URDF)."""

from __future__ import annotations

import json

import mujoco
import yourdfpy
from helpers import ROOT

from modarm_jax.cli import main

DEMO_DESIGN = "experiments/tasks/demo_design.json"
DEMO_TASKS = "experiments/tasks/demo_tasks.json"


def test_check_prints_table_and_writes_json(capsys, tmp_path):
    out_json = tmp_path / "check.json"
    rc = main(["check", str(ROOT / DEMO_DESIGN), str(ROOT / DEMO_TASKS), "--restarts", "4",
               "--json", str(out_json)])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    assert "base_pedestal -> shoulder" in out and "pos err [mm]" in out
    data = json.loads(out_json.read_text())
    assert len(data["tasks"]) == 5 and data["num_joints"] == 5
    assert sum(t["reached"] for t in data["tasks"]) >= 4
    assert all(len(t["q"]) == 5 for t in data["tasks"])


def test_export_writes_loadable_files(tmp_path, capsys):
    mjcf, urdf = tmp_path / "arm.xml", tmp_path / "arm.urdf"
    assert main(["export", str(ROOT / DEMO_DESIGN), "--mjcf", str(mjcf), "--urdf", str(urdf)]) == 0
    m = mujoco.MjModel.from_xml_path(str(mjcf))
    assert m.njnt == 5 and mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool") >= 0
    u = yourdfpy.URDF.load(str(urdf), load_meshes=False)
    assert "tool" in u.link_map and len(u.actuated_joint_names) == 5

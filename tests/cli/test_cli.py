"""The modarm CLI: library listing, check table, export files, and clean errors."""

from __future__ import annotations

import json

import mujoco
import yourdfpy

from modarm_jax.cli import main

DEMO_DESIGN = "experiments/tasks/demo_design.json"
DEMO_TASKS = "experiments/tasks/demo_tasks.json"


def test_library_lists_all_modules(capsys):
    assert main(["library"]) == 0
    out = capsys.readouterr().out
    for name in ("base_flange", "shoulder", "elbow", "wrist", "gripper", "bend_90"):
        assert name in out
    assert "-160..+160" in out and "13 modules" in out


def test_check_prints_table_and_writes_json(capsys, tmp_path):
    from helpers import ROOT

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
    from helpers import ROOT

    mjcf, urdf = tmp_path / "arm.xml", tmp_path / "arm.urdf"
    assert main(["export", str(ROOT / DEMO_DESIGN), "--mjcf", str(mjcf), "--urdf", str(urdf)]) == 0
    m = mujoco.MjModel.from_xml_path(str(mjcf))
    assert m.njnt == 5 and mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool") >= 0
    u = yourdfpy.URDF.load(str(urdf), load_meshes=False)
    assert "tool" in u.link_map and len(u.actuated_joint_names) == 5


def test_errors_are_one_line_messages(tmp_path, capsys):
    bad = tmp_path / "design.json"
    bad.write_text(json.dumps({"modules": ["shoulder", "gripper"]}))
    assert main(["export", str(bad), "--mjcf", str(tmp_path / "x.xml")]) == 2
    err = capsys.readouterr().err
    assert "must start with a base" in err and str(bad) in err and "Traceback" not in err
    tasks = tmp_path / "tasks.json"
    tasks.write_text(json.dumps({"tasks": [{"position": [0, 0, 0.5], "direction": [0, 0, 0]}]}))
    from helpers import ROOT

    assert main(["check", str(ROOT / DEMO_DESIGN), str(tasks)]) == 2
    assert "tasks[0].direction: zero direction" in capsys.readouterr().err
    assert main(["--library", str(tmp_path / "missing"), "library"]) == 2
    assert "library folder does not exist" in capsys.readouterr().err


def test_compilation_cache_is_written_and_can_be_turned_off(tmp_path, monkeypatch):
    import os
    import subprocess
    import sys

    from helpers import ROOT

    from modarm_jax.cli import compilation_cache_dir

    monkeypatch.setenv("MODARM_CACHE_DIR", "")
    assert compilation_cache_dir() is None
    monkeypatch.delenv("MODARM_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compilation_cache_dir() == tmp_path / "xdg" / "modarm_jax" / "xla"
    env = dict(os.environ, MODARM_CACHE_DIR=str(tmp_path / "cache"))
    cmd = [sys.executable, "-m", "modarm_jax.cli", "check", str(ROOT / DEMO_DESIGN),
           str(ROOT / DEMO_TASKS), "--restarts", "2"]  # fmt: skip
    subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=600)
    assert any((tmp_path / "cache").iterdir()), "no compilation was cached"

"""`modarm check` (the table and its JSON) and `modarm export` (loadable MJCF and URDF)."""

from __future__ import annotations

import json

import mujoco
import pytest
import yourdfpy
from helpers import ROOT

from modarm_jax.cli import main

DEMO_DESIGN = "experiments/tasks/demo_design.json"
DEMO_TASKS = "experiments/tasks/demo_tasks.json"


def test_check_prints_table_and_writes_json(capsys, tmp_path):
    """The physical checks by default (each task's self-collision and torque ratio reported, a
    reached task passes both); --paper-checks: the paper's acceptance, nothing of them."""
    out_json = tmp_path / "check.json"
    rc = main(["check", str(ROOT / DEMO_DESIGN), str(ROOT / DEMO_TASKS), "--restarts", "4",
               "--json", str(out_json)])  # fmt: skip
    assert rc == 0
    out = capsys.readouterr().out
    assert "base_pedestal -> shoulder" in out and "pos err [mm]" in out and "self-coll." in out
    data = json.loads(out_json.read_text())
    assert data["constraints"] == "physical"
    assert len(data["tasks"]) == 5 and data["num_joints"] == 5
    assert all(len(t["q"]) == 5 for t in data["tasks"])
    for t in data["tasks"]:
        assert t["torque_ok"] == (t["torque_ratio"] <= 1.0)
        assert not t["reached"] or (t["self_collision_free"] and t["torque_ok"])
    rc = main(["check", str(ROOT / DEMO_DESIGN), str(ROOT / DEMO_TASKS), "--restarts", "4",
               "--json", str(out_json), "--paper-checks"])  # fmt: skip
    assert rc == 0 and "paper checks" in capsys.readouterr().out
    data = json.loads(out_json.read_text())
    assert data["constraints"] == "paper"
    assert sum(t["reached"] for t in data["tasks"]) >= 4
    assert all("self_collision_free" not in t for t in data["tasks"])
    # --payload overrides the tasks' payloads: 100 kg at the tool overloads a joint everywhere
    rc = main(["check", str(ROOT / DEMO_DESIGN), str(ROOT / DEMO_TASKS), "--restarts", "4",
               "--json", str(out_json), "--payload", "100"])  # fmt: skip
    assert rc == 0
    data = json.loads(out_json.read_text())
    assert all(not t["torque_ok"] and not t["reached"] for t in data["tasks"])


def test_export_writes_loadable_files(tmp_path, capsys):
    mjcf, urdf = tmp_path / "arm.xml", tmp_path / "arm.urdf"
    assert main(["export", str(ROOT / DEMO_DESIGN), "--mjcf", str(mjcf), "--urdf", str(urdf)]) == 0
    m = mujoco.MjModel.from_xml_path(str(mjcf))
    assert m.njnt == 5 and mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool") >= 0
    u = yourdfpy.URDF.load(str(urdf), load_meshes=False)
    assert "tool" in u.link_map and len(u.actuated_joint_names) == 5


@pytest.mark.bad_input
def test_check_refuses_bad_input_before_any_work(tmp_path, capsys, monkeypatch):
    """Each a one-line error and exit 2, before evaluate runs (it is replaced by a failure)."""
    import modarm_jax.reach as reach

    def boom(*a, **k):
        raise AssertionError("evaluated before the input was checked")

    monkeypatch.setattr(reach, "evaluate", boom)
    listed = tmp_path / "listed.json"
    listed.write_text('{"modules": ["base_pedestal", ["elbow"], "gripper"]}')
    cases = [
        ([str(ROOT / DEMO_DESIGN), "--json", str(tmp_path / "no" / "x.json")],
         f"--json: the folder {tmp_path / 'no'} does not exist"),
        ([str(ROOT / DEMO_DESIGN), "--json", str(tmp_path)], "is a folder; give a file path"),
        ([str(listed)], "modules[1]: expected a module name (a string), got ['elbow']"),
        ([str(ROOT / DEMO_DESIGN), "--payload", "-2"], "--payload: a payload must be 0..100 kg"),
        ([str(ROOT / DEMO_DESIGN), "--restarts", "0"], "--restarts: must be an integer >= 1"),
    ]  # fmt: skip
    for argv, message in cases:
        design, *rest = argv
        assert main(["check", design, str(ROOT / DEMO_TASKS), *rest]) == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err

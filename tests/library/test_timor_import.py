"""Timor modules.json import: the imported library loads with its masses and limits, its tool
pose equals the Timor transforms chained by hand, unsupported modules are named (each reason),
existing folders are refused or replaced, and `modarm library import` prints what was imported
and skipped. The fixture modules.json is described in conftest.py.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from modarm_jax.errors import LibraryError, ModarmError
from modarm_jax.library import import_timor, load_library

RX = np.diag([1.0, -1.0, -1.0, 1.0])
# Timor module ID -> (input connector, output connector), chosen by hand for the FK check
CONNECTORS = {
    "100": ("100_base", "100_out"),
    "200": ("200_in", "200_out"),
    "300": ("300_proximal_connector", "300_distal_connector"),
    "400": ("400_proximal", "400_distal"),
    "450": ("450_in", "450_out"),
    "500": ("500_in", "500_tcp"),
    "550": ("550_in", "550_tcp"),
}
NAMES = {
    "100": "pedestal_base",
    "200": "revolute_joint",
    "300": "powerball_pb",
    "400": "straight_link_300",
    "450": "adapter_80_50",
    "500": "gripper",
    "550": "small_gripper",
}


def test_imported_library_loads_with_masses_and_limits(report, lib, timor_data):
    assert {m.timor_id: m.name for m in report.imported} == NAMES
    again = load_library(report.out_dir)
    assert again.names == lib.names and again.max_joints_per_module == 2
    by_id = {m["header"]["ID"]: m for m in timor_data["modules"]}
    for tid, name in NAMES.items():
        timor_mass = sum(b["mass"] for b in by_id[tid]["bodies"])
        assert lib[name].mass == pytest.approx(timor_mass if timor_mass > 0 else 1e-6, rel=1e-12)
        limits = [
            (j["limits"]["positionLower"], j["limits"]["positionUpper"])
            for j in by_id[tid]["joints"]
        ]
        assert lib[name].joint_ranges == limits  # exact: written with repr()
    kinds = {n: (lib[n].kind, lib[n].end_effector) for n in lib.names}
    assert kinds == {
        "pedestal_base": ("base", False),
        "revolute_joint": ("active", False),
        "powerball_pb": ("active", False),
        "straight_link_300": ("passive", False),
        "adapter_80_50": ("passive", False),
        "gripper": ("passive", True),
        "small_gripper": ("passive", True),
    }
    # meshes: the STL's bounding box; a missing mesh file: a padded box, said in the notes
    (box,) = [g for lk in lib["straight_link_300"].links for g in lk.geoms]
    assert box.kind == "box" and box.size == pytest.approx((0.08, 0.08, 0.3))
    notes = " ".join(report.by_timor_id("500").notes)
    assert "finger.stl" in notes and "mesh file not found" in notes
    assert "bounding box" in " ".join(report.by_timor_id("400").notes)
    assert "placeholder" in " ".join(report.by_timor_id("100").notes)
    # inertia (with off-diagonal terms) survives, as the tensor about the COM
    distal = next(lk for lk in lib["revolute_joint"].links if lk.name == "m_200_distal")
    R = np.array(by_id["200"]["joints"][0]["poseChild"])[:3, :3]  # body axes in link axes
    I_body = R.T @ distal.inertia @ R  # back into the Timor body axes
    np.testing.assert_allclose(I_body, [[1e-3, 1e-5, 0], [1e-5, 9e-4, 0], [0, 0, 4e-4]], atol=1e-15)
    manifest = json.loads((report.out_dir / "library.json").read_text())
    assert manifest["imported_from"]["modules"]["powerball_pb"] == {
        "ID": "300",
        "name": "PowerBall PB",
    }
    assert {s["ID"] for s in manifest["imported_from"]["skipped"]} == {"600", "700"}


def _timor_tool_pose(timor_data, ids, q, rot) -> np.ndarray:
    """Timor's assembly by hand: connected connectors face each other (Rx(pi)), the base
    connector sits at Rx(pi) in the world, a joint is poseParent . Rz(q) . poseChild."""
    by_id = {m["header"]["ID"]: m for m in timor_data["modules"]}
    T_conn, k = np.eye(4), 0
    for tid in ids:
        mod = by_id[tid]
        c_in, c_out = CONNECTORS[tid]
        place = {
            c["ID"]: (b["ID"], np.array(c["pose"])) for b in mod["bodies"] for c in b["connectors"]
        }
        b_in, P_in = place[c_in]
        body = {b_in: T_conn @ RX @ np.linalg.inv(P_in)}
        for j in mod["joints"]:  # listed along the chain in the fixture
            body[j["child"]] = (
                body[j["parent"]] @ np.array(j["poseParent"]) @ rot((0, 0, 1), q[k])
                @ np.array(j["poseChild"])
            )  # fmt: skip
            k += 1
        b_out, P_out = place[c_out]
        T_conn = body[b_out] @ P_out
    return T_conn


@pytest.mark.parametrize(
    "ids", [("100", "200", "300", "400", "200", "500"), ("100", "300", "450", "550")]
)
def test_tool_pose_equals_the_timor_chain(lib, timor_data, rot, tool_pose, ids):
    names = [NAMES[i] for i in ids]
    design = lib.design(names)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = np.array([rng.uniform(lo, hi) for m in design.modules for lo, hi in m.joint_ranges])
        want = _timor_tool_pose(timor_data, ids, q, rot)
        np.testing.assert_allclose(tool_pose(lib, names, q), want, atol=1e-12)
    # the compiled chain (what the search and IK use) agrees too
    from modarm_jax.compiler import compile_chain
    from modarm_jax.kinematics import forward as kinematics

    ch = compile_chain(design)
    qp = np.zeros(ch.num_slots)
    qp[: len(q)] = q
    p, R = kinematics.fk(ch, qp)
    np.testing.assert_allclose(p, want[:3, 3], atol=2e-5)  # float32
    np.testing.assert_allclose(R, want[:3, :3], atol=2e-5)


@pytest.mark.bad_input
def test_unsupported_modules_are_named(tmp_path, timor_json, timor_data):
    out = tmp_path / "lib"
    with pytest.raises(LibraryError) as info:
        import_timor(timor_json, out)
    msg = str(info.value)
    assert isinstance(info.value, ModarmError)
    assert "'Linear Axis' (ID 600)" in msg and "prismatic" in msg
    assert "'T Hub' (ID 700)" in msg and "3 connectors" in msg
    assert not out.exists() or not list(out.glob("*.urdf"))  # nothing written


def _one(timor_data, tid) -> dict:
    return copy.deepcopy(next(m for m in timor_data["modules"] if m["header"]["ID"] == tid))


def _broken(timor_data) -> dict[str, tuple[dict, str]]:
    no_limits = _one(timor_data, "200")
    del no_limits["joints"][0]["limits"]
    inf_limits = _one(timor_data, "200")
    inf_limits["joints"][0]["limits"]["positionUpper"] = float("inf")
    passive = _one(timor_data, "200")
    passive["joints"][0]["passive"] = True
    three = _one(timor_data, "300")  # a third revolute joint between body_3 and a new body
    three["bodies"][2]["connectors"] = []
    three["bodies"].append(copy.deepcopy(three["bodies"][2]) | {"ID": "300_body_4"})
    three["bodies"][3]["connectors"] = _one(timor_data, "300")["bodies"][2]["connectors"]
    three["joints"].append(three["joints"][1] | {"ID": "300_joint_3", "parent": "300_body_3",
                                                 "child": "300_body_4"})  # fmt: skip
    branch = _one(timor_data, "400")  # a revolute joint to a body off the in->out path
    branch["bodies"].append({"ID": "400_flap", "mass": 0.1, "r_com": [0, 0, 0],
                             "inertia": np.eye(3).tolist(), "connectors": []})  # fmt: skip
    branch["joints"] = [_one(timor_data, "200")["joints"][0] | {"ID": "400_flap_joint",
                        "parent": "400", "child": "400_flap"}]  # fmt: skip
    loop = _one(timor_data, "300")
    loop["joints"].append(loop["joints"][0] | {"ID": "300_extra"})
    wrong = {}  # fields of the wrong type, and Timor's L5 inertia (Ixx + Iyy < Izz)
    for label, change in {
        "text mass": lambda b: b.update(mass="heavy"),
        "null mass": lambda b: b.update(mass=None),
        "ragged inertia": lambda b: b.update(inertia=[[1e-3, 0], [0, 1e-3, 0], [0, 0, 1e-3]]),
        "unphysical inertia": lambda b: b.update(
            inertia=np.diag([3.28e-4, 3.28e-4, 7.43e-4]).tolist()
        ),  # fmt: skip
    }.items():
        m = _one(timor_data, "200")
        change(m["bodies"][0])
        wrong[label] = m
    text_torque = _one(timor_data, "200")
    text_torque["joints"][0]["limits"]["peakTorque"] = "high"
    body_text = _one(timor_data, "200")
    body_text["bodies"][0] = "body"
    joint_text = _one(timor_data, "200")
    joint_text["joints"][0] = "joint"
    return {
        "text mass": (wrong["text mass"], r"must be numbers \(mass 'heavy'\)"),
        "null mass": (wrong["null mass"], r"must be numbers \(mass None\)"),
        "ragged inertia": (wrong["ragged inertia"], "must be numbers"),
        "unphysical inertia": (wrong["unphysical inertia"], "triangle inequality A \\+ B >= C"),
        "text torque": (text_torque, "torque and velocity limits must be numbers.*'high'"),
        "body text": (body_text, "a body must be an object, got str"),
        "joint text": (joint_text, "malformed module entry"),
        "missing limits": (no_limits, "without limits"),
        "infinite limits": (inf_limits, "non-finite position limits"),
        "passive joint": (passive, "passive joints"),
        "three joints": (three, "3 revolute joints .* more than the 2 supported"),
        "branching": (branch, "branching: revolute joint '400_flap_joint'"),
        "loop": (loop, "do not form a tree"),
    }


@pytest.mark.parametrize(
    "case",
    ["missing limits", "infinite limits", "passive joint", "three joints", "branching", "loop",
     "text mass", "null mass", "ragged inertia", "unphysical inertia", "text torque",
     "body text", "joint text"],
)  # fmt: skip
@pytest.mark.bad_input
def test_each_unsupported_reason(tmp_path, timor_data, case):
    mod, reason = _broken(timor_data)[case]
    mod["header"]["name"] = "Broken"
    data = {"modules": [_one(timor_data, "100"), mod, _one(timor_data, "500")]}
    src = tmp_path / "modules.json"
    src.write_text(json.dumps(data))
    tid = mod["header"]["ID"]
    with pytest.raises(LibraryError, match=rf"'Broken' \(ID {tid}\): .*{reason}"):
        import_timor(src, tmp_path / "lib")
    r = import_timor(src, tmp_path / "lib", skip_unsupported=True)
    assert [s.timor_name for s in r.skipped] == ["Broken"]
    assert r.library.names == ["gripper", "pedestal_base"]


def test_old_list_format_and_existing_folders(tmp_path, timor_data):
    src = tmp_path / "modules.json"  # the older schema: a bare list of modules
    src.write_text(json.dumps([m for m in timor_data["modules"] if m["header"]["ID"] < "600"]))
    out = tmp_path / "lib"
    r = import_timor(src, out)
    assert r.skipped == [] and len(r.library.modules) == 7
    with pytest.raises(LibraryError, match="already holds a library"):
        import_timor(src, out)
    (out / "stale.urdf").write_text("<robot/>")
    r2 = import_timor(src, out, overwrite=True)
    assert not (out / "stale.urdf").exists() and r2.library.names == r.library.names

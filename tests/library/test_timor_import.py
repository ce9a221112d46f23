"""Timor modules.json import and connector rules: the imported library loads with its masses and
limits, its tool pose equals the Timor transforms chained by hand, unsupported modules are named,
and Library.design, the design generators, the beam search and the env mask respect the rules.

The fixture tests/data/timor_modules.json (written by tests/data/make_timor_modules.py) holds a
massless base, a one-joint and a two-joint (PowerBall-like) module, a passive link with an STL
mesh, an 80->50 mm flange adapter, two end-effectors (80 and 50 mm) and two unsupported modules
(a prismatic axis and a three-connector hub).
"""

from __future__ import annotations

import argparse
import copy
import itertools
import json

import numpy as np
import pytest
from helpers import DATA
from urdfs import write_library

from modarm_jax.design_search import (
    beam_search,
    count_designs,
    crossover,
    enumerate_designs,
    module_sets,
    mutate,
    random_design,
    task_features,
)
from modarm_jax.errors import DesignError, LibraryError, ModarmError
from modarm_jax.library import add_import_parser, import_timor, load_library

FIXTURE = DATA / "timor_modules.json"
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


@pytest.fixture(scope="module")
def timor_data() -> dict:
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    return import_timor(FIXTURE, tmp_path_factory.mktemp("timor") / "lib", skip_unsupported=True)


@pytest.fixture(scope="module")
def lib(report):
    return report.library


# ------------------------------------------------------------------------------ the import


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


def _rot(axis, q):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(q) * K + (1 - np.cos(q)) * K @ K
    return T


def _timor_tool_pose(timor_data, ids, q) -> np.ndarray:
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
                body[j["parent"]] @ np.array(j["poseParent"]) @ _rot((0, 0, 1), q[k])
                @ np.array(j["poseChild"])
            )  # fmt: skip
            k += 1
        b_out, P_out = place[c_out]
        T_conn = body[b_out] @ P_out
    return T_conn


def _our_tool_pose(lib, names, q) -> np.ndarray:
    T, k = np.eye(4), 0
    for n in names:
        m = lib[n]
        for pj in m.joints:
            T = T @ pj.T_seg_joint @ _rot(pj.axis, q[k])
            k += 1
        T = T @ m.T_seg_out
    return T


@pytest.mark.parametrize(
    "ids", [("100", "200", "300", "400", "200", "500"), ("100", "300", "450", "550")]
)
def test_tool_pose_equals_the_timor_chain(lib, timor_data, ids):
    names = [NAMES[i] for i in ids]
    design = lib.design(names)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = np.array([rng.uniform(lo, hi) for m in design.modules for lo, hi in m.joint_ranges])
        want = _timor_tool_pose(timor_data, ids, q)
        np.testing.assert_allclose(_our_tool_pose(lib, names, q), want, atol=1e-12)
    # the compiled chain (what the search and IK use) agrees too
    from modarm_jax.compiler import compile_chain
    from modarm_jax.kinematics import forward as kinematics

    ch = compile_chain(design)
    qp = np.zeros(ch.num_slots)
    qp[: len(q)] = q
    p, R = kinematics.fk(ch, qp)
    np.testing.assert_allclose(p, want[:3, 3], atol=2e-5)  # float32
    np.testing.assert_allclose(R, want[:3, :3], atol=2e-5)


def test_unsupported_modules_are_named(tmp_path, timor_data):
    out = tmp_path / "lib"
    with pytest.raises(LibraryError) as info:
        import_timor(FIXTURE, out)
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
    return {
        "missing limits": (no_limits, "without limits"),
        "infinite limits": (inf_limits, "non-finite position limits"),
        "passive joint": (passive, "passive joints"),
        "three joints": (three, "3 revolute joints .* more than the 2 supported"),
        "branching": (branch, "branching: revolute joint '400_flap_joint'"),
        "loop": (loop, "do not form a tree"),
    }


@pytest.mark.parametrize(
    "case",
    ["missing limits", "infinite limits", "passive joint", "three joints", "branching", "loop"],
)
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


def test_cli_prints_imported_and_skipped(tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="modarm library")
    add_import_parser(parser.add_subparsers(dest="sub", required=True))
    args = parser.parse_args(["import", str(FIXTURE), "--out", str(tmp_path / "a"),
                              "--skip-unsupported"])  # fmt: skip
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "imported 7 modules" in out and "powerball_pb" in out and "PowerBall PB" in out
    assert "skipped 2 unsupported modules" in out
    assert "'Linear Axis' (ID 600)" in out and "prismatic" in out and "'T Hub' (ID 700)" in out
    args = parser.parse_args(["import", str(FIXTURE), "--out", str(tmp_path / "b")])
    with pytest.raises(LibraryError, match="--skip-unsupported"):
        args.func(args)


# ------------------------------------------------------------------------------ connector rules


def test_connector_rules_in_the_library(lib):
    assert lib.has_connector_rules
    assert not lib.can_follow("adapter_80_50", "gripper")
    assert lib.can_follow("adapter_80_50", "small_gripper")
    assert not lib.can_follow("revolute_joint", "small_gripper")
    assert lib.can_follow("pedestal_base", "powerball_pb")
    F = lib.follow_matrix
    assert F.shape == (7, 7) and F.dtype == bool and not F.flags.writeable
    for (i, a), (j, b) in itertools.product(enumerate(lib.names), repeat=2):
        assert F[i, j] == lib.can_follow(a, b)
    with pytest.raises(DesignError) as info:
        lib.design(["pedestal_base", "revolute_joint", "adapter_80_50", "gripper"])
    msg = str(info.value)
    assert "'gripper' at position 3 cannot follow 'adapter_80_50'" in msg
    assert "size [0.05]" in msg and "size [0.08]" in msg and "gender 'm'" in msg
    with pytest.raises(DesignError, match="'small_gripper' at position 2 cannot follow"):
        lib.design(["pedestal_base", "revolute_joint", "small_gripper"])
    lib.design(["pedestal_base", "revolute_joint", "adapter_80_50", "small_gripper"])


def _valid(lib, d) -> bool:
    try:
        lib.design(d)
        return True
    except DesignError:
        return False


def test_enumeration_and_counting_respect_the_rules(lib):
    kinds = module_sets(lib)
    for n in (2, 3, 4, 5):
        got = list(enumerate_designs(lib, n))
        brute = [
            (b, *mid, e)
            for k in range(n - 1)
            for b in kinds.bases
            for mid in itertools.product(kinds.middles, repeat=k)
            for e in kinds.ends
            if _valid(lib, (b, *mid, e))
        ]
        assert got == brute  # same designs, same order (shortest first)
        assert count_designs(lib, n) == len(got)
    assert (
        count_designs(lib, 3) == 5
    )  # base->gripper, and base->{joint, PB, link}->gripper, adapter->small


def test_random_mutation_and_crossover_respect_the_rules(lib):
    rng = np.random.default_rng(1)
    s = module_sets(lib)
    designs = [random_design(rng, lib, 6) for _ in range(300)]
    assert all(_valid(lib, d) and 2 <= len(d) <= 6 for d in designs)
    assert {len(d) for d in designs} == {2, 3, 4, 5, 6}
    assert any("small_gripper" in d for d in designs) and any("gripper" in d for d in designs)
    changed = 0
    for a, b in zip(designs[::2], designs[1::2], strict=True):
        m = mutate(rng, a, s, 6)
        c = crossover(rng, a, b, 6, s)
        assert _valid(lib, m) and _valid(lib, c) and len(m) <= 6 and len(c) <= 6
        changed += m != a
    assert changed > 100


def test_beam_search_and_env_mask_respect_the_rules(lib):
    import jax.numpy as jnp

    from modarm_jax.kinematics import module_tables
    from modarm_jax.rl import ActionTable, make_env
    from modarm_jax.tasks import make_tasks

    tables = module_tables(lib)
    M = len(lib.names)
    rng = np.random.default_rng(0)
    feats = task_features(make_tasks([[0.3, 0.0, 0.5]], [[0.0, 0.0, 1.0]]))

    def q_fn(partial, feats):  # random values: the masks alone decide validity
        return rng.normal(size=(partial.shape[0], M))

    res = beam_search(q_fn, tables, feats, beam_width=6, max_modules=5, follow=lib.follow_matrix)
    found = [[lib.names[i] for i in row if i >= 0] for row in res.modules]
    assert found and all(_valid(lib, d) for d in found)
    loose = beam_search(q_fn, tables, feats, beam_width=6, max_modules=5)
    assert not all(_valid(lib, [lib.names[i] for i in row if i >= 0]) for row in loose.modules)

    table = ActionTable(
        is_base=tables.is_base,
        is_end_effector=tables.is_end_effector,
        mass=tables.mass,
        num_joints=tables.num_joints,
        follow=jnp.asarray(lib.follow_matrix),
    )
    env = make_env(table, lambda *a: jnp.asarray(False))
    idx = {n: i for i, n in enumerate(lib.names)}

    def allowed(names):
        config = jnp.asarray([idx[n] for n in names] + [-1] * (15 - len(names)), jnp.int32)
        return {lib.names[i] for i in np.flatnonzero(np.asarray(env.action_mask(config)))}

    assert allowed([]) == {"pedestal_base"}
    assert allowed(["pedestal_base", "adapter_80_50"]) == {"small_gripper"}
    assert allowed(["pedestal_base", "powerball_pb"]) == set(lib.names) - {
        "pedestal_base", "small_gripper"
    }  # fmt: skip
    assert allowed(["pedestal_base", "powerball_pb", "gripper"]) == set()
    no_rules = make_env(table.replace(follow=None), lambda *a: jnp.asarray(False))
    config = jnp.asarray([idx["pedestal_base"], idx["adapter_80_50"]] + [-1] * 13, jnp.int32)
    assert int(np.sum(no_rules.action_mask(config))) == M - 1


def test_libraries_without_rules_are_unchanged(tiny_library):
    assert not tiny_library.has_connector_rules
    assert tiny_library.follow_matrix.all() and module_sets(tiny_library).nxt is None
    assert tiny_library.can_follow("gripper", "base")


def test_hand_written_rules_and_their_errors(tmp_path):
    folder = write_library(tmp_path / "lib")
    rules = {"connectors": {"bend_90": {"out": {"type": "iso", "size": 50, "gender": "male"}},
                            "gripper": {"in": {"type": "iso", "size": [63], "gender": "f"}}}}  # fmt: skip
    (folder / "library.json").write_text(json.dumps(rules))
    lib = load_library(folder)
    assert lib.can_follow("roll", "gripper")  # roll has no rule: fits anything
    assert not lib.can_follow("bend_90", "gripper")  # 50 != 63
    with pytest.raises(DesignError, match="cannot follow 'bend_90'"):
        lib.design(["base", "bend_90", "gripper"])
    assert all("bend_90" not in d[-2:-1] for d in enumerate_designs(lib, 4))
    bad = {
        "unknown module": ({"nope": {"in": {}}}, r"connectors\.nope: no module 'nope'"),
        "bad gender": ({"roll": {"in": {"gender": "x"}}}, r"connectors\.roll\.in\.gender"),
        "base input": ({"base": {"in": {}}}, r"connectors\.base\.in: 'base' is a base"),
        "eef output": ({"gripper": {"out": {}}}, r"'gripper' is an end-effector"),
        "unknown key": ({"roll": {"in": {"kind": "iso"}}}, r"unknown keys \['kind'\]"),
        "bad side": ({"roll": {"left": {}}}, r'"in" and/or "out"'),
        "bad size": ({"roll": {"in": {"size": [[1]]}}}, r"connectors\.roll\.in\.size"),
    }
    for case, (section, pattern) in bad.items():
        (folder / "library.json").write_text(json.dumps({"connectors": section}))
        with pytest.raises(LibraryError, match=pattern) as info:
            load_library(folder)
        assert "library.json" in str(info.value), case


# ------------------------------------------------------------------------------ search
# The device IK compiles per table shape: the default test uses a one-joint-per-module import
# (the shapes of tests/test_search.py); the two-joint library (twice the chain slots, several
# CPU minutes of compilation) runs with --runslow.


def _tasks_of(lib, names, qs):
    from modarm_jax.tasks import make_tasks

    poses = [_our_tool_pose(lib, names, q) for q in qs]
    return make_tasks([T[:3, 3] for T in poses], [T[:3, 2] for T in poses], eps_p=0.05)


def test_search_runs_on_an_imported_library(tmp_path, timor_data):
    from modarm_jax.design_search import search

    data = {"modules": [m for m in timor_data["modules"] if m["header"]["ID"] != "300"]}
    src = tmp_path / "modules.json"
    src.write_text(json.dumps(data))
    lib = import_timor(src, tmp_path / "lib", skip_unsupported=True).library
    assert lib.max_joints_per_module == 1 and count_designs(lib, 4) == 10
    names = ("pedestal_base", "revolute_joint", "revolute_joint", "gripper")
    tasks = _tasks_of(lib, names, ([0.4, 0.9], [-1.2, 0.5]))
    r = search(tasks, lib, "exhaustive", max_modules=4, budget=10, batch_sizes=(64,), top_k=1,
               key=0, progress=False)  # fmt: skip
    assert r.num_evaluated == 10 and _valid(lib, r.design)
    assert r.feasible and r.design == names


@pytest.mark.slow
def test_search_with_two_joint_modules(lib):
    from modarm_jax.design_search import GAConfig, search

    names = ("pedestal_base", "powerball_pb", "gripper")
    tasks = _tasks_of(lib, names, ([0.4, 0.9], [-1.2, 0.5]))
    ex = search(tasks, lib, "exhaustive", max_modules=3, budget=5, batch_sizes=(64,), top_k=1,
                key=0, progress=False)  # fmt: skip
    assert ex.num_evaluated == 5 and _valid(lib, ex.design)
    assert ex.feasible and ex.design == names
    ga = search(tasks, lib, "ga", max_modules=4, budget=12, batch_sizes=(64,), top_k=1, key=1,
                ga=GAConfig(population=6), progress=False)  # fmt: skip
    assert _valid(lib, ga.design) and ga.num_evaluated <= 12

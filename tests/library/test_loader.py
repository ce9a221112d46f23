"""Library folders and design validation: the bundled and user libraries load, folder and
design errors are clear, and connector rules written by hand in library.json are parsed and
checked."""

from __future__ import annotations

import json

import pytest
from urdfs import active, base, gripper, tiny_library, write_library

from modarm_jax import DesignError, LibraryError
from modarm_jax.design_search import enumerate_designs, module_sets
from modarm_jax.library import NMAX, load_library


def test_bundled_library_has_the_papers_13_modules(library):
    kinds = [m.kind for m in library.modules]
    assert len(library.modules) == 13
    assert kinds.count("base") == 2 and kinds.count("active") == 3 and kinds.count("passive") == 8
    assert any(m.end_effector for m in library.modules)
    for m in library.modules:
        assert m.mass > 0
    # Table 1 mass caps and ranges of the active modules (shoulder, elbow, wrist)
    actives = sorted((m for m in library.modules if m.kind == "active"), key=lambda m: -m.mass)
    caps = [4.5, 3.0, 2.0]
    ranges_deg = [160, 145, 120]
    for m, cap, rng in zip(actives, caps, ranges_deg, strict=True):
        assert m.mass <= cap
        ((lo, hi),) = m.joint_ranges
        assert abs(hi - lo - 2 * rng * 3.141592653589793 / 180) < 0.05


def test_user_folder_loads_like_the_bundled_one(tmp_path):
    lib = load_library(write_library(tmp_path))
    d = lib.design(["base", "roll", "link_300", "pitch", "gripper"])
    assert d.num_joints == 2 and d.names[0] == "base"
    assert d.mass == pytest.approx(2.0 + 1.5 + 0.4 + 1.5 + 0.35)


@pytest.mark.bad_input
def test_library_folder_errors(tmp_path):
    with pytest.raises(LibraryError, match="does not exist"):
        load_library(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LibraryError, match=r"no \*\.urdf"):
        load_library(tmp_path / "empty")
    folder = write_library(tmp_path / "nobase", {"roll": active(), "gripper": gripper()})
    with pytest.raises(LibraryError, match="no base module"):
        load_library(folder)


@pytest.mark.bad_input
def test_library_json_fields_and_robot_names(tmp_path, caplog):
    """An unknown library.json field (a typo) and a boolean joint count are refused; two files
    declaring one robot name are refused, a robot name other than the file name is reported."""
    folder = write_library(
        tmp_path / "lib", {"base": base(), "roll": active(), "gripper": gripper()}
    )
    for text, pattern in (
        ('{"conectors": {}}', r"library.json: unknown field 'conectors'"),
        (
            '{"max_joints_per_module": true}',
            r"max_joints_per_module: must be an integer >= 1, got True",
        ),
    ):
        (folder / "library.json").write_text(text)
        with pytest.raises(LibraryError, match=pattern):
            load_library(folder)
    (folder / "library.json").unlink()
    (folder / "roll2.urdf").write_text(active())  # <robot name="roll"> again
    with pytest.raises(LibraryError, match=r"roll2.urdf: robot name 'roll' already declared"):
        load_library(folder)
    (folder / "roll2.urdf").write_text(active(name="rolling"))
    with caplog.at_level("WARNING", logger="modarm_jax.library"):
        lib = load_library(folder)
    assert "roll2" in lib.names
    assert any("differs from the file name" in r.getMessage() for r in caplog.records)


@pytest.mark.bad_input
def test_design_errors(tiny_library):
    lib = tiny_library
    with pytest.raises(DesignError, match=r"modules\[1\]: expected a module name.*\['roll'\]"):
        lib.design(["base", ["roll"], "gripper"])
    with pytest.raises(DesignError, match=r"modules\[1\]: expected a module name.*\{'b': 1\}"):
        lib.design(["base", {"b": 1}, "gripper"])
    with pytest.raises(DesignError, match="must be a list of module names, got None"):
        lib.design(None)
    with pytest.raises(DesignError, match=r"unknown module name 'elbowz'"):
        lib.design(["base", "elbowz", "gripper"])
    with pytest.raises(DesignError, match=r"must start with a base.*'roll'"):
        lib.design(["roll", "gripper"])
    with pytest.raises(DesignError, match=r"second base module 'base' at position 2"):
        lib.design(["base", "roll", "base", "gripper"])
    with pytest.raises(DesignError, match=r"'link_300' at position 3 after the end-effector"):
        lib.design(["base", "roll", "gripper", "link_300"])
    too_long = ["base"] + ["link_150"] * (NMAX - 1) + ["gripper"]
    with pytest.raises(DesignError, match=rf"{NMAX + 1} modules, more than Nmax={NMAX}"):
        lib.design(too_long)
    with pytest.raises(DesignError, match="does not end with an end-effector"):
        lib.design(["base", "roll"])
    assert lib.design(["base", "roll"], complete=False).num_joints == 1
    assert len(lib.design(["base"] + ["link_150"] * (NMAX - 2) + ["gripper"])) == NMAX


def test_tiny_library_fixture_is_complete():
    assert set(tiny_library()) >= {"base", "roll", "pitch", "gripper"}


def test_libraries_without_rules_are_unchanged(tiny_library):
    assert not tiny_library.has_connector_rules
    assert tiny_library.follow_matrix.all() and module_sets(tiny_library).nxt is None
    assert tiny_library.can_follow("gripper", "base")


@pytest.mark.bad_input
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

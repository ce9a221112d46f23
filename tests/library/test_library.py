"""Library loading and design validation: the convention, and a clear error for each mistake."""

from __future__ import annotations

import re

import pytest
from urdfs import active, base, gripper, link, tiny_library, write_library

from modarm_jax import DesignError, LibraryError, ModarmError
from modarm_jax.library import NMAX, load_library, load_module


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


def test_tiny_library_kinds(tiny_library):
    by = {m.name: m for m in tiny_library.modules}
    assert by["base"].kind == "base" and not by["base"].end_effector
    assert by["roll"].kind == "active" and by["roll"].num_joints == 1
    assert by["link_300"].kind == "passive"
    assert by["gripper"].end_effector and by["gripper"].num_joints == 0  # fingers are not IK joints
    assert by["roll"].mass == pytest.approx(1.5)


def test_user_folder_loads_like_the_bundled_one(tmp_path):
    lib = load_library(write_library(tmp_path))
    d = lib.design(["base", "roll", "link_300", "pitch", "gripper"])
    assert d.num_joints == 2 and d.names[0] == "base"
    assert d.mass == pytest.approx(2.0 + 1.5 + 0.4 + 1.5 + 0.35)


def _load_one(tmp_path, name, text):
    p = tmp_path / f"{name}.urdf"
    p.write_text(text)
    return p


BAD_MODULES = {
    "missing_interface": (
        link()
        .replace('<link name="interface_out"/>', "")
        .replace(
            '<joint name="out" type="fixed"><parent link="tube"/><child link="interface_out"/>\n'
            '    <origin xyz="0 0 0.3" rpy="0 0 0"/></joint>',
            "",
        ),
        r"interface_out.*missing interface link",
    ),
    "two_revolute": (
        active().replace(
            '<joint name="out" type="fixed"><parent link="rotor"/><child link="interface_out"/>',
            '<link name="rotor2"/><joint name="q2" type="revolute"><parent link="rotor"/>'
            '<child link="rotor2"/><axis xyz="0 1 0"/><limit lower="-1" upper="1"/></joint>'
            '<joint name="out" type="fixed"><parent link="rotor2"/><child link="interface_out"/>',
        ),
        r"joint 'q2'.*2 revolute joints",
    ),
    "prismatic": (
        active().replace('type="revolute"', 'type="prismatic"'),
        r"joint 'q'.*'prismatic'",
    ),
    "continuous": (
        active().replace('type="revolute"', 'type="continuous"'),
        r"joint 'q'.*'continuous'",
    ),
    "reversed_limits": (active(lower=1.0, upper=-1.0), r"joint 'q'.*lower=1.0 >= upper=-1.0"),
    "missing_limits": (
        re.sub(r"<limit [^>]*/>", "", active()),
        r"joint 'q'.*without <limit",
    ),
    "zero_mass": (
        link().replace('<mass value="0.4"/>', '<mass value="0"/>'),
        r"link 'tube'.*mass.*0",
    ),
    "negative_mass": (link().replace('<mass value="0.4"/>', '<mass value="-2"/>'), r"mass.*-2"),
    "broken_xml": (link().replace("</robot>", "<robot"), r"xml: broken XML"),
    "in_not_root": (
        link().replace(
            '<link name="interface_in"/>',
            '<link name="interface_in"/><link name="x"/>'
            '<joint name="xj" type="fixed"><parent link="x"/><child link="interface_in"/></joint>',
        ),
        r"interface_in.*must be the root",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_MODULES))
def test_malformed_module_names_file_element_value(tmp_path, case):
    text, pattern = BAD_MODULES[case]
    p = _load_one(tmp_path, case, text)
    with pytest.raises(LibraryError, match=pattern) as info:
        load_module(p)
    assert str(p) in str(info.value)
    assert isinstance(info.value, ModarmError)


def test_two_joint_module_allowed_when_the_library_says_so(tmp_path):
    text, _ = BAD_MODULES["two_revolute"]
    mods = {"base": base(), "two": text, "gripper": gripper()}
    folder = write_library(tmp_path / "lib", mods)
    with pytest.raises(LibraryError, match="max_joints_per_module=1"):
        load_library(folder)
    (folder / "library.json").write_text('{"max_joints_per_module": 2}')
    lib = load_library(folder)
    assert lib["two"].num_joints == 2
    assert lib.design(["base", "two", "two", "gripper"]).num_joints == 4


def test_library_folder_errors(tmp_path):
    with pytest.raises(LibraryError, match="does not exist"):
        load_library(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(LibraryError, match=r"no \*\.urdf"):
        load_library(tmp_path / "empty")
    folder = write_library(tmp_path / "nobase", {"roll": active(), "gripper": gripper()})
    with pytest.raises(LibraryError, match="no base module"):
        load_library(folder)


def test_design_errors(tiny_library):
    lib = tiny_library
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

"""Loading one module URDF: the interface convention, module kinds, and a clear error naming
file, element and value for each mistake."""

from __future__ import annotations

import re

import pytest
from urdfs import active, base, gripper, link, write_library

from modarm_jax import LibraryError, ModarmError
from modarm_jax.library import load_library, load_module


def test_tiny_library_kinds(tiny_library):
    by = {m.name: m for m in tiny_library.modules}
    assert by["base"].kind == "base" and not by["base"].end_effector
    assert by["roll"].kind == "active" and by["roll"].num_joints == 1
    assert by["link_300"].kind == "passive"
    assert by["gripper"].end_effector and by["gripper"].num_joints == 0  # fingers are not IK joints
    assert by["roll"].mass == pytest.approx(1.5)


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
    "zero_effort": (active().replace('effort="10"', 'effort="0"'), r"joint 'q'.*effort=0\.0"),
    "negative_effort": (active().replace('effort="10"', 'effort="-5"'), r"joint 'q'.*effort=-5"),
    "nan_effort": (active().replace('effort="10"', 'effort="nan"'), r"joint 'q'.*effort=nan"),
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
    # the tree (a cycle hung the loader) and every number it reads
    "cycle": (
        link().replace(
            '<link name="interface_out"/>',
            '<link name="interface_out"/><link name="a"/><link name="b"/>'
            '<joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>'
            '<joint name="ba" type="fixed"><parent link="b"/><child link="a"/></joint>',
        ),
        r"link 'a'.*not reached from the root.*cycle",
    ),
    "two_parents": (
        link().replace(
            "</robot>",
            '<joint name="again" type="fixed"><parent link="interface_in"/>'
            '<child link="tube"/></joint></robot>',
        ),
        r"joint 'again'.*'tube' already has the parent joint 'mount'",
    ),
    "nan_joint_origin": (
        link().replace('<origin xyz="0 0 0.3" rpy="0 0 0"/>', '<origin xyz="nan 0 0.3"/>'),
        r"joint 'out' origin.*non-finite",
    ),
    "far_joint_origin": (
        link().replace('<origin xyz="0 0 0.3" rpy="0 0 0"/>', '<origin xyz="0 0 1e30"/>'),
        r"joint 'out' origin.*more than 10 m",
    ),
    "nan_inertial_origin": (
        link().replace('<origin xyz="0 0 0.15"/><mass', '<origin xyz="0 nan 0.15"/><mass'),
        r"link 'tube' inertial origin.*non-finite",
    ),
    "nan_radius": (link().replace('radius="0.02"', 'radius="nan"'), r"link 'tube' collision.*nan"),
    "negative_radius": (link().replace('radius="0.02"', 'radius="-0.02"'), r"size \[-0.02"),
    "huge_box": (
        active().replace('<box size="0.03 0.03', '<box size="0.03 300'),
        r"link 'rotor' collision.*300",
    ),
    "nan_collision_origin": (
        link().replace('<collision><origin xyz="0 0 0.15"/>', '<collision><origin xyz="inf 0 0"/>'),
        r"link 'tube' collision origin.*non-finite",
    ),
    "inertia_triangle": (
        link().replace(
            'ixx="0.0004" iyy="0.0004" izz="0.0004"', 'ixx="0.0001" iyy="0.0001" izz="0.0004"'
        ),  # fmt: skip
        r"link 'tube' inertial inertia.*triangle inequality",
    ),
    "nan_inertia": (link().replace('ixx="0.0004"', 'ixx="nan"'), r"inertia.*non-finite"),
    "huge_mass": (link().replace('<mass value="0.4"/>', '<mass value="5e6"/>'), r"mass.*5000000"),
    "huge_limit": (active(lower=-100.0, upper=2.0), r"joint 'q'.*lower=-100.0 rad"),
    "huge_effort": (
        active().replace('effort="10"', 'effort="1e9"'),
        r"joint 'q'.*effort=1000000000.0 N m is more",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_MODULES))
@pytest.mark.bad_input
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


@pytest.mark.bad_input
def test_massless_link_with_geometry_is_reported_at_every_load(tmp_path, caplog):
    head, rotor = active().split('<link name="rotor">')
    p = _load_one(tmp_path, "roll", head + '<link name="rotor">' + re.sub(
        r"<inertial>.*?</inertial>", "", rotor, count=1))  # fmt: skip
    for _ in range(2):  # parsed, then (with the cache on) from the parse cache
        caplog.clear()
        with caplog.at_level("WARNING", logger="modarm_jax.library"):
            load_module(p)
        assert any("'rotor'" in r.getMessage() and "weighs nothing" in r.getMessage()
                   for r in caplog.records)  # fmt: skip


def test_a_joint_module_without_interface_in_is_reported_as_a_base(tmp_path, caplog):
    p = _load_one(tmp_path, "elbow", active().replace('"interface_in"', '"input"'))
    with caplog.at_level("WARNING", logger="modarm_jax.library"):
        m = load_module(p)
    assert m.kind == "base"
    assert any("no 'interface_in' link, so it loads as a base" in r.getMessage()
               for r in caplog.records)  # fmt: skip


def test_effort_is_read_and_optional(tmp_path):
    """A joint's <limit effort> becomes its torque limit [N m]; without it there is none (inf)."""
    with_effort = load_module(_load_one(tmp_path, "roll", active()))
    assert with_effort.joints[0].effort == pytest.approx(10.0)
    text = active(name="roll2").replace(' effort="10"', "")
    without = load_module(_load_one(tmp_path, "roll2", text))
    assert without.joints[0].effort == float("inf")

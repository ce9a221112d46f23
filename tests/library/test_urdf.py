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


def test_effort_is_read_and_optional(tmp_path):
    """A joint's <limit effort> becomes its torque limit [N m]; without it there is none (inf)."""
    with_effort = load_module(_load_one(tmp_path, "roll", active()))
    assert with_effort.joints[0].effort == pytest.approx(10.0)
    text = active(name="roll2").replace(' effort="10"', "")
    without = load_module(_load_one(tmp_path, "roll2", text))
    assert without.joints[0].effort == float("inf")

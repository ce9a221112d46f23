"""Tiny module URDFs written by the tests (a base, roll/pitch joints, a bend, a gripper)."""

from __future__ import annotations

from pathlib import Path

INERTIA = '<inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/>'


def _inertial(mass: float, z: float) -> str:
    return (
        f'<inertial><origin xyz="0 0 {z}"/><mass value="{mass}"/>'
        + INERTIA.format(i=mass * 1e-3)
        + "</inertial>"
    )


def base(name="base", h=0.1) -> str:
    return f"""<robot name="{name}">
  <link name="body">{_inertial(2.0, h / 2)}
    <collision><origin xyz="0 0 {h / 2}"/><geometry><cylinder radius="0.06" length="{h}"/></geometry></collision>
  </link>
  <link name="interface_out"/>
  <joint name="out" type="fixed"><parent link="body"/><child link="interface_out"/><origin xyz="0 0 {h}"/></joint>
</robot>"""


def active(name="roll", axis="0 0 1", h=0.06, lower=-2.5, upper=2.5, extra="") -> str:
    return f"""<robot name="{name}">
  <link name="interface_in"/>
  <link name="housing">{_inertial(1.0, h / 4)}
    <collision><origin xyz="0 0 {h / 4}"/><geometry><cylinder radius="0.02" length="{h / 2}"/></geometry></collision>
  </link>
  <link name="rotor">{_inertial(0.5, h / 4)}
    <collision><origin xyz="0 0 {h / 4}"/><geometry><box size="0.03 0.03 {h / 2}"/></geometry></collision>
  </link>
  <link name="interface_out"/>
  <joint name="mount" type="fixed"><parent link="interface_in"/><child link="housing"/></joint>
  <joint name="q" type="revolute"><parent link="housing"/><child link="rotor"/>
    <origin xyz="0 0 {h / 2}" rpy="0 0 0"/><axis xyz="{axis}"/>
    <limit lower="{lower}" upper="{upper}" effort="10" velocity="1"/></joint>
  <joint name="out" type="fixed"><parent link="rotor"/><child link="interface_out"/><origin xyz="0 0 {h / 2}"/></joint>
  {extra}
</robot>"""


def link(name="link", length=0.3, rpy="0 0 0") -> str:
    return f"""<robot name="{name}">
  <link name="interface_in"/>
  <link name="tube">{_inertial(0.4, length / 2)}
    <collision><origin xyz="0 0 {length / 2}"/><geometry><cylinder radius="0.02" length="{length}"/></geometry></collision>
  </link>
  <link name="interface_out"/>
  <joint name="mount" type="fixed"><parent link="interface_in"/><child link="tube"/></joint>
  <joint name="out" type="fixed"><parent link="tube"/><child link="interface_out"/>
    <origin xyz="0 0 {length}" rpy="{rpy}"/></joint>
</robot>"""


def gripper(name="gripper", length=0.08) -> str:
    return f"""<robot name="{name}">
  <link name="interface_in"/>
  <link name="palm">{_inertial(0.3, length / 2)}
    <collision><origin xyz="0 0 {length / 2}"/><geometry><box size="0.04 0.06 {length}"/></geometry></collision>
  </link>
  <link name="finger">{_inertial(0.05, 0.02)}
    <collision><origin xyz="0 0 0.02"/><geometry><box size="0.01 0.01 0.04"/></geometry></collision>
  </link>
  <link name="tool"/>
  <joint name="mount" type="fixed"><parent link="interface_in"/><child link="palm"/></joint>
  <joint name="finger" type="revolute"><parent link="palm"/><child link="finger"/>
    <origin xyz="0 0.02 {length}"/><axis xyz="1 0 0"/><limit lower="0" upper="1.57" effort="1" velocity="1"/></joint>
  <joint name="tcp" type="fixed"><parent link="palm"/><child link="tool"/><origin xyz="0 0 {length}"/></joint>
</robot>"""


def tiny_library() -> dict[str, str]:
    """name -> URDF text of a 7-module library with roll and pitch joints and a 90 deg bend."""
    return {
        "base": base(),
        "roll": active("roll", axis="0 0 1"),
        "pitch": active("pitch", axis="0 1 0", lower=-2.0, upper=2.0),
        "link_300": link("link_300", 0.3),
        "link_150": link("link_150", 0.15),
        "bend_90": link("bend_90", 0.05, rpy="0 1.5707963267948966 0"),
        "gripper": gripper(),
    }


def write_library(folder: Path, modules: dict[str, str] | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in (modules or tiny_library()).items():
        (folder / f"{name}.urdf").write_text(text)
    return folder

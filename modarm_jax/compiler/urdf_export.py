"""A design as one URDF: a link per global frame joined by revolute joints in chain order, every
module link fixed to its frame with its inertial and geoms (visual = collision), ending in a
link `tool`. Loads back with yourdfpy."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from modarm_jax.compiler.elements import fmt
from modarm_jax.compiler.placement import (
    PlacedDesign,
    PlacedLink,
    assemble,
    geom_in_link,
    link_body_name,
)
from modarm_jax.kinematics import rpy_from_matrix
from modarm_jax.library import Design, LinkInfo

__all__ = ["urdf_string", "write_urdf"]


def _urdf_origin(parent: ET.Element, T: np.ndarray) -> None:
    ET.SubElement(parent, "origin", xyz=fmt(T[:3, 3]), rpy=fmt(rpy_from_matrix(T[:3, :3])))


def _add_frame_links(robot: ET.Element, asm: PlacedDesign) -> dict[int, str]:
    """Links `frameKK` joined by the revolute joints; {frame index: link name}."""
    frame_link = {0: "world"}
    for k, pj in enumerate(asm.joints, start=1):
        ln = f"frame{k:02d}"
        ET.SubElement(robot, "link", name=ln)
        j = ET.SubElement(robot, "joint", name=pj.name, type="revolute")
        ET.SubElement(j, "parent", link=frame_link[k - 1])
        ET.SubElement(j, "child", link=ln)
        _urdf_origin(j, pj.T_prev_joint)
        ET.SubElement(j, "axis", xyz=fmt(pj.axis))
        ET.SubElement(
            j,
            "limit",
            lower=f"{pj.lower:.17g}",
            upper=f"{pj.upper:.17g}",
            effort="100",
            velocity="2",
        )
        frame_link[k] = ln
    return frame_link


def _add_inertial(link: ET.Element, lk: LinkInfo) -> None:
    inert = ET.SubElement(link, "inertial")
    ET.SubElement(inert, "origin", xyz=fmt(lk.com), rpy="0 0 0")
    ET.SubElement(inert, "mass", value=f"{lk.mass:.17g}")
    I = lk.inertia
    ET.SubElement(
        inert, "inertia", ixx=f"{I[0, 0]:.17g}", iyy=f"{I[1, 1]:.17g}", izz=f"{I[2, 2]:.17g}",
        ixy=f"{I[0, 1]:.17g}", ixz=f"{I[0, 2]:.17g}", iyz=f"{I[1, 2]:.17g}",
    )  # fmt: skip


def _add_geoms(link: ET.Element, pl: PlacedLink) -> None:
    """Each geom of the link twice, as `visual` and `collision` (URDF full sizes)."""
    for g in pl.link.geoms:
        T = geom_in_link(pl, g)
        for tag in ("visual", "collision"):
            el = ET.SubElement(link, tag)
            _urdf_origin(el, T)
            geo = ET.SubElement(el, "geometry")
            if g.kind == "box":
                ET.SubElement(geo, "box", size=fmt(g.size))
            elif g.kind == "cylinder":
                ET.SubElement(
                    geo, "cylinder", radius=f"{g.size[0]:.17g}", length=f"{g.size[1]:.17g}"
                )
            else:
                ET.SubElement(geo, "sphere", radius=f"{g.size[0]:.17g}")


def _add_fixed_joint(robot: ET.Element, name: str, parent: str, child: str, T: np.ndarray) -> None:
    """A fixed joint `name` placing link `child` at T in link `parent`."""
    j = ET.SubElement(robot, "joint", name=name, type="fixed")
    ET.SubElement(j, "parent", link=parent)
    ET.SubElement(j, "child", link=child)
    _urdf_origin(j, T)


def urdf_string(design: Design, robot_name: str = "arm") -> str:
    """One URDF of the assembled arm; ends in a link `tool`; revolute joints in chain order."""
    asm = assemble(design)
    robot = ET.Element("robot", name=robot_name)
    ET.SubElement(robot, "link", name="world")
    frame_link = _add_frame_links(robot, asm)
    for pl in asm.links:
        name = link_body_name(pl)
        link = ET.SubElement(robot, "link", name=name)
        if pl.link.mass > 0:
            _add_inertial(link, pl.link)
        _add_geoms(link, pl)
        _add_fixed_joint(robot, f"{name}__fixed", frame_link[pl.frame], name, pl.T_frame_link)
    ET.SubElement(robot, "link", name="tool")
    _add_fixed_joint(robot, "tool_fixed", frame_link[asm.num_joints], "tool", asm.T_last_tool)
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def write_urdf(design: Design, path: str | Path) -> Path:
    """Write the assembled arm as one URDF (loads back with yourdfpy)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(urdf_string(design))
    return path

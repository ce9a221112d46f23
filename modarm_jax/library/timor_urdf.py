"""URDF text of an imported Timor module: links with inertia and geometry, the mount joint, the
module's joints and the output joint; numbers written exactly (repr)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from modarm_jax.kinematics.geometry import rpy_from_matrix
from modarm_jax.library.timor_parse import _Body, _inv

if TYPE_CHECKING:
    from modarm_jax.library.timor_convert import _Names, _Tree

__all__: list[str] = []

_RX_PI = np.diag([1.0, -1.0, -1.0, 1.0])


def _num(x: float) -> str:
    x = float(x)
    return "0" if abs(x) < 1e-15 else repr(x)


def _origin_xml(T: np.ndarray) -> str:
    xyz = " ".join(_num(v) for v in T[:3, 3])
    rpy = " ".join(_num(float(v)) for v in rpy_from_matrix(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _urdf_text(
    names: _Names,
    ends: tuple[str, str],
    bodies: dict[str, _Body],
    shapes: dict[str, list[tuple[str, tuple, np.ndarray]]],
    tree: _Tree,
    T_in: np.ndarray,
    c_out: tuple,
) -> str:
    """The module's URDF: ends = (root link, end link); T_in: the input connector in its body
    frame; c_out: the output connector (body, id, T_body_conn, spec)."""
    root, end = ends
    lines = [f'<robot name="{names.name}">']
    lines.append(f"  <!-- imported from Timor module ID {names.tid!r}, name {names.tname!r} -->")
    lines.append(f'  <link name="{root}"/>')
    for b in tree.order:
        lines += _link_lines(names.links[b], bodies[b], tree.L[b], shapes[b])
    lines.append(f'  <link name="{end}"/>')
    # input: interface_in (or the world) = input connector . Rx(pi)
    T_mount = _RX_PI @ _inv(T_in)
    lines.append(
        f'  <joint name="mount" type="fixed"><parent link="{root}"/>'
        f'<child link="{names.links[tree.order[0]]}"/>{_origin_xml(T_mount)}</joint>'
    )
    lines += _joint_lines(names, tree)
    b_out = c_out[0]
    lines.append(
        f'  <joint name="out" type="fixed"><parent link="{names.links[b_out]}"/>'
        f'<child link="{end}"/>{_origin_xml(tree.L[b_out] @ c_out[2])}</joint>'
    )
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


def _link_lines(link: str, body: _Body, Lb: np.ndarray, shapes: list) -> list[str]:
    """One body as a link: its inertia about the COM in the link frame and its geometry (as both
    visual and collision)."""
    lines = [f'  <link name="{link}">']
    if body.mass > 0:
        R = Lb[:3, :3]
        com = R @ body.com + Lb[:3, 3]
        I = R @ body.inertia @ R.T
        xyz = " ".join(_num(v) for v in com)
        lines.append(
            f'    <inertial><origin xyz="{xyz}" rpy="0 0 0"/><mass value="{_num(body.mass)}"/>'
            f'<inertia ixx="{_num(I[0, 0])}" ixy="{_num(I[0, 1])}" ixz="{_num(I[0, 2])}" '
            f'iyy="{_num(I[1, 1])}" iyz="{_num(I[1, 2])}" izz="{_num(I[2, 2])}"/></inertial>'
        )
    for tag in ("visual", "collision"):
        for gtype, size, T in shapes:
            if gtype == "box":
                geo = f'<box size="{" ".join(_num(s) for s in size)}"/>'
            elif gtype == "cylinder":
                geo = f'<cylinder radius="{_num(size[0])}" length="{_num(size[1])}"/>'
            else:
                geo = f'<sphere radius="{_num(size[0])}"/>'
            lines.append(f"    <{tag}>{_origin_xml(Lb @ T)}<geometry>{geo}</geometry></{tag}>")
    lines.append("  </link>")
    return lines


def _joint_lines(names: _Names, tree: _Tree) -> list[str]:
    """The module's joints in the order their child bodies were reached; a joint reached from
    its child side is written inverted (inv(poseChild) . Rz(q) . inv(poseParent))."""
    lines = []
    for b in tree.order[1:]:
        j, a, forward = tree.reached_by[b]
        E1, E2 = (j.T_pj, j.T_jc) if forward else (_inv(j.T_jc), _inv(j.T_pj))
        head = (
            f'  <joint name="{names.joints[j.id]}" type="{j.type}">'
            f'<parent link="{names.links[a]}"/><child link="{names.links[b]}"/>'
        )
        if j.type == "fixed":
            lines.append(head + f"{_origin_xml(tree.L[a] @ E1 @ E2)}</joint>")
            continue
        lim = f'lower="{_num(j.lower)}" upper="{_num(j.upper)}"'
        if np.isfinite(j.effort):
            lim += f' effort="{_num(j.effort)}"'
        if np.isfinite(j.velocity):
            lim += f' velocity="{_num(j.velocity)}"'
        lines.append(
            head + f'{_origin_xml(tree.L[a] @ E1)}<axis xyz="0 0 1"/><limit {lim}/></joint>'
        )
    return lines

"""Loading one module URDF (yourdfpy) and checking the interface convention.

Joints on the path from the root to the output/tool are fixed or revolute with limits; each
mistake raises a LibraryError naming the file, the element and the value.
"""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from modarm_jax.errors import LibraryError
from modarm_jax.host import read_input_bytes
from modarm_jax.library.modules import (
    IN_LINK,
    OUT_LINK,
    TOOL_LINK,
    Geom,
    LinkInfo,
    Module,
    PathJoint,
)
from modarm_jax.library.parse_cache import cached_module, keep_module
from modarm_jax.library.urdf_checks import check_numbers, check_tree

__all__ = ["load_module"]


def _err(path: Path, element: str, msg: str) -> LibraryError:
    return LibraryError(f"{path}: {element}: {msg}")


def _parse_xml(path: Path) -> None:
    try:
        ET.parse(path)
    except ET.ParseError as e:
        raise _err(path, "xml", f"broken XML ({e})") from None
    except OSError as e:
        raise _err(path, "file", f"cannot read ({e})") from None


def _load_urdf(path: Path):
    import yourdfpy

    _parse_xml(path)
    logging.getLogger("yourdfpy").setLevel(logging.ERROR)
    try:  # NaN and inf are refused afterwards, by name (urdf_checks): no numpy warnings here
        with np.errstate(invalid="ignore", over="ignore"):
            return yourdfpy.URDF.load(
                str(path),
                build_scene_graph=False,
                build_collision_scene_graph=False,
                load_meshes=False,
                load_collision_meshes=False,
            )
    except Exception as e:  # yourdfpy raises assorted errors for malformed robots
        raise _err(path, "robot", f"yourdfpy cannot load it ({type(e).__name__}: {e})") from None


def _origin(T) -> np.ndarray:
    return np.eye(4) if T is None else np.asarray(T, dtype=np.float64)


def _revolute_rot(axis: np.ndarray, q: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(q) * K + (1 - np.cos(q)) * (K @ K)
    return T


def load_module(path: str | Path, max_joints: int = 1) -> Module:
    """Load one module URDF and check the interface convention; raises LibraryError. A module
    parsed before from the same bytes comes from the parse cache (library/parse_cache.py)."""
    path = Path(path)
    data = read_input_bytes(path, LibraryError)
    module = cached_module(data, max_joints, path)
    if module is None:
        module = _parse_module(path, max_joints)
        keep_module(data, max_joints, module)
    for note in module.warnings:  # also for a cached module: every load says it
        logging.getLogger("modarm_jax.library").warning("%s: %s", path, note)
    return module


def _parse_module(path: Path, max_joints: int) -> Module:
    """Parse and check one module URDF (yourdfpy)."""
    urdf = _load_urdf(path)
    robot = urdf.robot
    name = path.stem  # the file name is the module name (robot name is informational)
    links, child_joint, root = _link_tree(path, robot)
    notes = check_numbers(path, robot)
    is_base, has_out, has_tool = _interfaces(path, links, root)
    end_link = OUT_LINK if has_out else TOOL_LINK
    chain_links = _chain_links(child_joint, root, end_link)
    path_joint_names = {child_joint[lk].name for lk in chain_links[1:]}
    _check_joints(path, robot.joints, path_joint_names, has_out)
    _check_path_joint_count(path, [child_joint[lk] for lk in chain_links[1:]], max_joints)
    total_mass = _total_mass(path, robot.links)
    seg_of, T_seg, path_joints = _segments(root, robot.joints, path_joint_names)
    infos = [_link_info(path, lk, seg_of[lk.name], T_seg[lk.name]) for lk in robot.links]
    if is_base and path_joints:  # e.g. a joint module whose interface_in was renamed
        notes += (f"no {IN_LINK!r} link, so it loads as a base (its root link {root!r} "
                  f"fixed to the world) with {len(path_joints)} joint(s); rename the input "
                  f"link {IN_LINK!r} if it is meant to follow another module",)  # fmt: skip
    if is_base:
        kind = "base"
    elif path_joints:
        kind = "active"
    else:
        kind = "passive"
    return Module(
        name=name,
        kind=kind,
        end_effector=has_tool,
        mass=total_mass,
        path=path,
        joints=tuple(path_joints),
        links=tuple(infos),
        T_seg_out=T_seg[end_link],
        robot_name=str(robot.name),
        warnings=notes,
    )


def _link_tree(path: Path, robot) -> tuple[dict, dict, str]:
    """The links by name, the joint above each child link, and the one root link (the tree
    checked: library.urdf_checks)."""
    links = {lk.name: lk for lk in robot.links}
    if not links:
        raise _err(path, "link", "the robot has no links")
    child_joint = {}
    for j in robot.joints:
        if j.parent not in links:
            raise _err(path, f"joint {j.name!r}", f"parent link {j.parent!r} does not exist")
        if j.child not in links:
            raise _err(path, f"joint {j.name!r}", f"child link {j.child!r} does not exist")
        child_joint[j.child] = j
    check_tree(path, links, robot.joints)
    roots = [n for n in links if n not in child_joint]
    return links, child_joint, roots[0]


def _interfaces(path: Path, links: dict, root: str) -> tuple[bool, bool, bool]:
    """(is_base, has_out, has_tool) from the interface links, checked against the convention."""
    is_base = IN_LINK not in links
    if not is_base and root != IN_LINK:
        raise _err(path, f"link {IN_LINK!r}", f"must be the root link, but the root is {root!r}")
    has_out, has_tool = OUT_LINK in links, TOOL_LINK in links
    if has_out and has_tool:
        raise _err(path, "link", f"has both {OUT_LINK!r} and {TOOL_LINK!r}; a module has one")
    if not has_out and not has_tool:
        raise _err(
            path,
            f"link {OUT_LINK!r}",
            f"missing interface link: no {OUT_LINK!r} (or {TOOL_LINK!r} for an end-effector)",
        )
    if is_base and has_tool:
        raise _err(path, f"link {IN_LINK!r}", "an end-effector needs an input interface link")
    return is_base, has_out, has_tool


def _chain_links(child_joint: dict, root: str, end_link: str) -> list[str]:
    """The links on the path from the root to the end link, root first."""
    chain_links = [end_link]
    while chain_links[-1] != root:
        chain_links.append(child_joint[chain_links[-1]].parent)
    chain_links.reverse()
    return chain_links


def _axis(j) -> np.ndarray:
    return np.asarray(j.axis if j.axis is not None else (1, 0, 0), dtype=np.float64)


def _check_joints(path: Path, joints: Iterable, path_joint_names: set[str], has_out: bool):
    """Joint types, revolute limits and axes; revolute joints off the path only in
    end-effectors."""
    for j in joints:
        elem = f"joint {j.name!r}"
        if j.type in ("prismatic", "continuous", "floating", "planar"):
            raise _err(path, elem, f"type {j.type!r} is not supported (use revolute or fixed)")
        if j.type not in ("revolute", "fixed"):
            raise _err(path, elem, f"unknown joint type {j.type!r}")
        if j.type == "revolute":
            lim = j.limit
            if lim is None or lim.lower is None or lim.upper is None:
                raise _err(path, elem, "revolute joint without <limit lower=... upper=...>")
            if not (np.isfinite(lim.lower) and np.isfinite(lim.upper)):
                raise _err(path, elem, f"non-finite limits lower={lim.lower} upper={lim.upper}")
            if lim.lower >= lim.upper:
                raise _err(
                    path, elem, f"reversed or empty limits lower={lim.lower} >= upper={lim.upper}"
                )
            effort = getattr(lim, "effort", None)
            if effort is not None and not (np.isfinite(effort) and effort > 0):
                raise _err(
                    path, elem, f"effort={effort}: the torque limit must be a finite number > 0 "
                    "[N m] (leave it out to skip the joint torque check)",
                )  # fmt: skip
            axis = _axis(j)
            if not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
                raise _err(path, elem, f"invalid axis {axis.tolist()}")
            if j.name not in path_joint_names and has_out:
                raise _err(
                    path,
                    elem,
                    f"revolute joint off the {IN_LINK!r}->{OUT_LINK!r} path (only end-effectors"
                    " may carry such joints, e.g. gripper fingers)",
                )


def _check_path_joint_count(path: Path, chain_joints: list, max_joints: int) -> None:
    """At most max_joints revolute joints on the input->output path."""
    n_path_rev = [j for j in chain_joints if j.type == "revolute"]
    if len(n_path_rev) > max_joints:
        raise _err(
            path,
            f"joint {n_path_rev[1].name!r}",
            f"{len(n_path_rev)} revolute joints on the path ({', '.join(j.name for j in n_path_rev)}),"
            f" more than max_joints_per_module={max_joints} (set it in library.json)",
        )


def _inertia(lk) -> np.ndarray:
    return np.asarray(lk.inertial.inertia if lk.inertial.inertia is not None else np.zeros((3, 3)))


def _total_mass(path: Path, links: Iterable) -> float:
    """The module's mass [kg]; every <inertial> needs a mass > 0 and a PSD inertia."""
    total_mass = 0.0
    for lk in links:
        if lk.inertial is None:
            continue
        m = lk.inertial.mass
        if m is None or not np.isfinite(m) or m <= 0:
            raise _err(path, f"link {lk.name!r} inertial mass", f"must be > 0, got {m}")
        I = _inertia(lk)
        ev = np.linalg.eigvalsh(0.5 * (I + I.T))
        if ev.min() < -1e-12 or not np.all(np.isfinite(I)):
            raise _err(
                path, f"link {lk.name!r} inertia", f"not positive semi-definite: {I.tolist()}"
            )
        total_mass += float(m)
    if total_mass <= 0:
        raise _err(path, "inertial", "module has zero total mass (no link has an <inertial>)")
    return total_mass


def _segments(root: str, joints: Iterable, path_joint_names: set[str]):
    """Place the links in segment frames: (segment of each link, link pose in its segment, the
    path joints). A link's segment index is the number of path joints above it."""
    seg_of: dict[str, int] = {root: 0}
    T_seg: dict[str, np.ndarray] = {root: np.eye(4)}
    path_joints: list[PathJoint] = []
    order = _topological(root, joints)
    for j in order:
        T_parent = T_seg[j.parent]
        T_joint = T_parent @ _origin(j.origin)
        if j.type == "revolute" and j.name in path_joint_names:
            axis = _axis(j)
            axis = axis / np.linalg.norm(axis)
            effort = float("inf") if j.limit.effort is None else float(j.limit.effort)
            path_joints.append(
                PathJoint(j.name, T_joint, axis, j.limit.lower, j.limit.upper, effort)
            )
            seg_of[j.child] = seg_of[j.parent] + 1
            T_seg[j.child] = np.eye(4)
        else:
            if j.type == "revolute":  # off-path joint (gripper finger): rest at 0 within limits
                q0 = float(np.clip(0.0, j.limit.lower, j.limit.upper))
                T_joint = T_joint @ _revolute_rot(_axis(j), q0)
            seg_of[j.child] = seg_of[j.parent]
            T_seg[j.child] = T_joint
    return seg_of, T_seg, path_joints


def _collision_geoms(path: Path, lk, T_link: np.ndarray) -> tuple[Geom, ...]:
    """The link's collision primitives placed in its segment frame."""
    geoms = []
    for c in lk.collisions:
        g = c.geometry
        T = T_link @ _origin(c.origin)
        elem = f"link {lk.name!r} collision"
        if g.box is not None:
            size = tuple(float(s) for s in g.box.size)
            geoms.append(Geom("box", size, T))
        elif g.cylinder is not None:
            geoms.append(Geom("cylinder", (float(g.cylinder.radius), float(g.cylinder.length)), T))
        elif g.sphere is not None:
            geoms.append(Geom("sphere", (float(g.sphere.radius),), T))
        else:
            raise _err(path, elem, "only box, cylinder and sphere collision geometry is supported")
        if min(geoms[-1].size) <= 0:
            raise _err(path, elem, f"non-positive size {geoms[-1].size}")
    return tuple(geoms)


def _link_info(path: Path, lk, segment: int, T_link: np.ndarray) -> LinkInfo:
    """One link with its geometry and its inertia about the COM rotated into the link frame."""
    geoms = _collision_geoms(path, lk, T_link)
    if lk.inertial is None:
        return LinkInfo(lk.name, segment, T_link, 0.0, np.zeros(3), np.zeros((3, 3)), geoms)
    To = _origin(lk.inertial.origin)
    I_local = _inertia(lk)
    return LinkInfo(
        lk.name,
        segment,
        T_link,
        float(lk.inertial.mass),
        To[:3, 3].copy(),
        To[:3, :3] @ I_local @ To[:3, :3].T,
        geoms,
    )


def _topological(root: str, joints: Iterable) -> list:
    by_parent: dict[str, list] = {}
    for j in joints:
        by_parent.setdefault(j.parent, []).append(j)
    out, stack = [], [root]
    while stack:
        lk = stack.pop()
        for j in by_parent.get(lk, []):
            out.append(j)
            stack.append(j.child)
    return out

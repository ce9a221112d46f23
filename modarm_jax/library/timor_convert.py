"""Converting one Timor module into our interface convention (library/README.md).

Mapping: interface_in = input connector frame . Rx(pi) (so its z points into the module, along
the chain), interface_out = output connector frame, tool = eef connector frame, a base's root
link = the world frame (its base connector at Rx(pi)). Bodies become links (inertia rotated into
the link frame), revolute joints keep their limits, primitives stay primitives and meshes become
boxes (timor_geometry).
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from modarm_jax.library.modules import Connector
from modarm_jax.library.timor_geometry import _shapes
from modarm_jax.library.timor_parse import (
    _as_list,
    _Body,
    _connector,
    _inv,
    _Joint,
    _parse_body,
    _parse_joint,
    _Unsupported,
)
from modarm_jax.library.timor_urdf import _urdf_text

__all__ = ["PLACEHOLDER_MASS"]

PLACEHOLDER_MASS = 1e-6  # [kg] given to a module Timor describes as massless (loader needs > 0)
_PLACEHOLDER_RADIUS = 0.01  # [m] solid sphere whose inertia the placeholder mass gets
_RESERVED_LINKS = {"interface_in", "interface_out", "tool", "base"}
_RESERVED_JOINTS = {"mount", "out"}


def _snake(text: str) -> str:
    s = re.sub(r"[^0-9a-zA-Z]+", "_", str(text)).strip("_").lower()
    s = re.sub(r"_+", "_", s)
    return s if s and not s[0].isdigit() else f"m_{s}"


def _unique(base: str, taken: set[str]) -> str:
    name, k = base, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


@dataclass
class _Plan:
    timor_id: str
    timor_name: str
    is_base: bool
    is_eef: bool
    urdf: str
    num_joints: int
    mass: float
    rules: dict  # {"in": Connector, "out": Connector} (sides that exist)
    notes: list[str]


@dataclass
class _Names:
    """The module's file name, Timor ID and name, and the URDF names of its bodies and joints."""

    name: str
    tid: str
    tname: str
    links: dict[str, str]  # body ID -> link name
    joints: dict[str, str]  # joint ID -> joint name


@dataclass
class _Tree:
    """The body/joint tree walked from the input body (breadth first)."""

    adj: dict[str, list[_Joint]]  # body -> its joints
    L: dict[str, np.ndarray]  # body frame in its URDF link frame
    reached_by: dict[str, tuple[_Joint, str, bool]]  # body -> (joint, from body, forward)
    order: list[str]  # bodies in the order reached, the input body first


def _convert(mod: dict, name: str, base_dir: Path, max_joints: int) -> _Plan:
    """Convert one Timor module to a URDF text (raises _Unsupported with the reason)."""
    header = mod.get("header") or {}
    tid, tname = str(header.get("ID", "?")), str(header.get("name", header.get("ID", "?")))
    notes: list[str] = []
    bodies, conns, joints = _parse_module(mod)
    i_in, base_mod, eef_mod = _input_connector(conns, joints, notes)
    c_in, c_out = conns[i_in], conns[1 - i_in]
    tree = _walk(bodies, joints, c_in[0])
    n_rev = _check_path(tree, joints, c_out[0], c_in[0], max_joints, eef_mod, notes)
    link_names, joint_names = _names(tree.order, joints)
    total = _placeholder_mass(bodies, c_in[0], notes)
    shapes = _shapes(bodies, conns, tree.adj, base_dir, notes)
    urdf = _urdf_text(
        _Names(name, tid, tname, link_names, joint_names),
        ("base" if base_mod else "interface_in", "tool" if eef_mod else "interface_out"),
        bodies,
        shapes,
        tree,
        c_in[2],
        c_out,
    )
    rules = {}
    if not base_mod:
        rules["in"] = c_in[3]
    if not eef_mod:
        rules["out"] = c_out[3]
    return _Plan(tid, tname, base_mod, eef_mod, urdf, n_rev, total, rules, notes)


def _parse_module(mod: dict) -> tuple[dict[str, _Body], list, list[_Joint]]:
    """The module's bodies by ID, its connectors (body, id, T_body_conn, spec) and joints."""
    bodies: dict[str, _Body] = {}
    conns: list[tuple[str, str, np.ndarray, Connector]] = []  # (body, id, T_body_conn, spec)
    for b in _as_list(mod.get("bodies")):
        body = _parse_body(b)
        if body.id in bodies:
            raise _Unsupported(f"body ID {body.id!r} is used twice")
        bodies[body.id] = body
        for c in _as_list(b.get("connectors")):
            cid, T, spec = _connector(c, f"body {body.id!r}")
            conns.append((body.id, cid, T, spec))
    if not bodies:
        raise _Unsupported("module has no bodies")
    joints = [_parse_joint(j, bodies) for j in _as_list(mod.get("joints"))]
    return bodies, conns, joints


def _input_connector(conns: list, joints: list[_Joint], notes: list[str]):
    """Which connector is the input (towards the base): (its index, is a base, is an eef)."""
    if len(conns) != 2:
        what = "branching" if len(conns) > 2 else "a chain module needs an input and an output"
        ids = ", ".join(c[1] for c in conns) or "none"
        raise _Unsupported(f"{len(conns)} connectors ({ids}); {what} (exactly 2 supported)")
    is_base = [c[3].type == "base" for c in conns]
    is_eef = [c[3].type == "eef" for c in conns]
    if sum(is_base) + sum(is_eef) > 1:
        raise _Unsupported("connectors of type 'base' and/or 'eef' on both sides")
    if any(is_base):
        i_in = is_base.index(True)
    elif any(is_eef):
        i_in = 1 - is_eef.index(True)
    else:
        g = [c[3].gender for c in conns]
        named = [re.search(r"proximal|(^|[^a-z])in([^a-z]|$)", c[1].lower()) for c in conns]
        if sorted(g) == ["f", "m"]:
            i_in = g.index("f")
        elif sum(bool(x) for x in named) == 1:
            i_in = [bool(x) for x in named].index(True)
            notes.append(f"input connector {conns[i_in][1]!r} chosen by its ID (genders {g})")
        else:
            children = {j.child for j in joints}
            roots = [k for k, c in enumerate(conns) if c[0] not in children]
            i_in = roots[0] if len(roots) == 1 else 0
            notes.append(
                f"input connector {conns[i_in][1]!r} chosen "
                + ("at the joint tree's root body" if len(roots) == 1 else "as the first listed")
                + f" (genders {g} do not tell the direction)"
            )
    return i_in, any(is_base), any(is_eef)


def _walk(bodies: dict[str, _Body], joints: list[_Joint], b_in: str) -> _Tree:
    """The body/joint graph must be a tree; walk it from the input body."""
    adj: dict[str, list[_Joint]] = {b: [] for b in bodies}
    for j in joints:
        adj[j.parent].append(j)
        adj[j.child].append(j)
    if len(joints) != len(bodies) - 1:
        raise _Unsupported(
            f"{len(bodies)} bodies and {len(joints)} joints do not form a tree (closed loop or "
            "disconnected bodies)"
        )
    L: dict[str, np.ndarray] = {b_in: np.eye(4)}
    reached_by: dict[str, tuple[_Joint, str, bool]] = {}
    order: list[str] = [b_in]
    queue = deque([b_in])
    while queue:
        a = queue.popleft()
        for j in adj[a]:
            b = j.child if j.parent == a else j.parent
            if b in L or b == a:
                continue
            forward = j.parent == a
            reached_by[b] = (j, a, forward)
            L[b] = np.eye(4) if j.type == "fixed" else (j.T_jc if forward else _inv(j.T_pj))
            order.append(b)
            queue.append(b)
    if len(order) != len(bodies):
        raise _Unsupported("bodies not connected to the input body by joints")
    return _Tree(adj, L, reached_by, order)


def _check_path(
    tree: _Tree,
    joints: list[_Joint],
    b_out: str,
    b_in: str,
    max_joints: int,
    eef_mod: bool,
    notes: list[str],
) -> int:
    """The number of revolute joints between the input and the output connector (at most
    max_joints); revolute joints off that path only in end-effectors."""
    path_bodies = [b_out]
    while path_bodies[-1] != b_in:
        path_bodies.append(tree.reached_by[path_bodies[-1]][1])
    path_joints = {tree.reached_by[b][0].id for b in path_bodies[:-1]}
    n_rev = sum(j.type == "revolute" and j.id in path_joints for j in joints)
    if n_rev > max_joints:
        raise _Unsupported(
            f"{n_rev} revolute joints between the input and the output connector, more than the "
            f"{max_joints} supported per module"
        )
    for j in joints:
        if j.type == "revolute" and j.id not in path_joints:
            if not eef_mod:
                raise _Unsupported(
                    f"branching: revolute joint {j.id!r} is off the input->output path"
                )
            notes.append(f"joint {j.id!r} off the tool path (e.g. a finger): kept at rest")
    for b in tree.order[1:]:
        j, _, forward = tree.reached_by[b]
        if not forward and j.type == "revolute":
            notes.append(
                f"joint {j.id!r} is crossed from its child body (as in Timor's model: "
                "inv(poseChild) . Rz(q) . inv(poseParent))"
            )
    return n_rev


def _names(order: list[str], joints: list[_Joint]) -> tuple[dict[str, str], dict[str, str]]:
    """URDF link names of the bodies and joint names of the joints (snake_case, unique)."""
    link_names: dict[str, str] = {}
    taken = set(_RESERVED_LINKS)
    for b in order:
        link_names[b] = _unique(_snake(b) if _snake(b) not in taken else _snake(b) + "_body", taken)
    jtaken = set(_RESERVED_JOINTS)
    joint_names = {j.id: _unique(_snake(j.id), jtaken) for j in joints}
    return link_names, joint_names


def _placeholder_mass(bodies: dict[str, _Body], b_in: str, notes: list[str]) -> float:
    """The module's mass [kg]; a massless module gets a placeholder so that the loader accepts
    it."""
    total = sum(b.mass for b in bodies.values())
    if total <= 0:
        bodies[b_in].mass = PLACEHOLDER_MASS
        bodies[b_in].com = np.zeros(3)
        bodies[b_in].inertia = np.eye(3) * 0.4 * PLACEHOLDER_MASS * _PLACEHOLDER_RADIUS**2
        notes.append(
            f"massless in Timor: body {b_in!r} given a placeholder {PLACEHOLDER_MASS:g} kg"
        )
        total = PLACEHOLDER_MASS
    return total

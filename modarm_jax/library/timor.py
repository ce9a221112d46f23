"""Import a Timor / CoBRA module library (`modules.json`) as a modarm_jax module library folder.

`import_timor(modules_json, out_dir)` writes one URDF per module in our interface convention
(library/README.md) plus a `library.json` with `max_joints_per_module` and the connector rules,
and returns an ImportReport; `add_import_parser` / `cmd_import` are the CLI wiring for
`modarm library import modules.json --out DIR [--skip-unsupported]`.

The Timor format as followed here (read in timor-python, github.com/JonathanKuelz/timor-python:
src/timor/Bodies.py, Joints.py, Module.py, Geometry.py, tests/data/schemas/ModuleSchema.json and
the sample libraries src/timor_sample_robots/IMPROV/modules.json and
geometric_primitive_modules/modules.json; no Timor code is used):

- The file is a list of modules, or an object {"modules": [...], ...} (newer files, which add
  model settings such as "ignore_collisions"). A module is {"header": {"ID", "name", ...},
  "bodies": [...], "joints": [...]}. Poses are 4x4 homogeneous matrices, SI units.
- A body is {"ID", "mass" [kg], "r_com" [m] (centre of mass in the body frame), "inertia"
  [kg m^2] (3x3 about the centre of mass, body axes: pinocchio's Inertia(mass, lever, I)),
  "collision"/"visual": [{"type", "parameters", "pose"}], "connectors": [...]}. Geometry
  parameters: box {x, y, z} (full extents), cylinder {r, z} (radius, length along its z; also
  radius/length), sphere {r}, mesh {file, scale}; "pose" is body -> geometry.
- A connector is {"ID", "pose" (body -> connector), "gender" (m/f/h, also male/female/
  hermaphroditic; default h), "type" (default ""), "size" (list; default [])}. Its frame
  "always points away from the body it is attached to". Two connectors fit when type and size
  are equal and the genders pair m-f or h-h (`Connector.connects`, `Gender.connects`). Bases are
  the modules with a connector of type "base", end-effectors those with one of type "eef"
  (`ModulesDB.bases` / `.end_effectors`); with m/f connectors the female one usually faces the
  base (`ModuleBase.debug_visualization`).
- Connected connectors face each other: connector b = connector a rotated by pi about x
  (`ModuleAssembly.assembly_graph`); the base connector sits at rotX(pi) in the world
  (`ModuleAssembly.to_pin_robot`), and the last frame (the eef connector) is the TCP.
- A joint is {"ID", "parent", "child" (body IDs), "type" (revolute | prismatic | fixed),
  "passive", "poseParent" (parent body -> joint frame; alias parent2joint), "poseChild" (joint
  frame -> child body; alias joint2child), "limits": {"positionLower", "positionUpper" [rad],
  "peakTorque" [N m], "velocity" [rad/s], ...}, "gearRatio", ...}; a revolute joint turns about
  the z-axis of its joint frame (pinocchio JointModelRZ): T_parent_child(q) = poseParent .
  Rz(q) . poseChild. Timor's model walks the body/joint graph from the base connector; a joint
  reached from its child side contributes inv(poseChild) . Rz(q) . inv(poseParent), which is
  what this importer writes for such joints too.

Mapping: interface_in = input connector frame . Rx(pi) (so its z points into the module, along
the chain), interface_out = output connector frame, tool = eef connector frame, a base's root
link = the world frame (its base connector at Rx(pi)). Bodies become links (inertia rotated into
the link frame), revolute joints keep their limits, primitives stay primitives; meshes become a
box: their bounding box when the mesh file can be read (STL, OBJ, VRML), else a box around the
body's connector, joint and COM points padded by MESH_PAD, each noted in the report.
"""

from __future__ import annotations

import argparse
import json
import re
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from modarm_jax.errors import LibraryError
from modarm_jax.host import read_json
from modarm_jax.kinematics.geometry import rpy_from_matrix
from modarm_jax.library.core import GENDERS, Connector, Library, load_library

__all__ = [
    "ImportedModule",
    "SkippedModule",
    "ImportReport",
    "import_timor",
    "add_import_parser",
    "cmd_import",
    "MESH_PAD",
    "PLACEHOLDER_MASS",
]

MESH_PAD = 0.03  # [m] padding of the fallback box of a mesh of unknown size
PLACEHOLDER_MASS = 1e-6  # [kg] given to a module Timor describes as massless (loader needs > 0)
_PLACEHOLDER_RADIUS = 0.01  # [m] solid sphere whose inertia the placeholder mass gets
_RX_PI = np.diag([1.0, -1.0, -1.0, 1.0])
_RESERVED_LINKS = {"interface_in", "interface_out", "tool", "base"}
_RESERVED_JOINTS = {"mount", "out"}


@dataclass(frozen=True)
class ImportedModule:
    """A converted module: our file name (name), the Timor header ID and name, our kind
    ("base" | "active" | "passive"), joints on the input->output path, mass [kg], notes."""

    name: str
    timor_id: str
    timor_name: str
    kind: str
    end_effector: bool
    num_joints: int
    mass: float
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class SkippedModule:
    """A module that cannot be represented, with the reason."""

    timor_id: str
    timor_name: str
    reason: str


@dataclass
class ImportReport:
    """What `import_timor` wrote (out_dir, one URDF per imported module, library.json) and what
    it skipped; library is the written folder loaded with load_library."""

    source: Path
    out_dir: Path
    imported: list[ImportedModule] = field(default_factory=list)
    skipped: list[SkippedModule] = field(default_factory=list)
    max_joints_per_module: int = 1
    library: Library | None = None

    def by_timor_id(self, timor_id: str) -> ImportedModule:
        return next(m for m in self.imported if m.timor_id == str(timor_id))

    def format(self) -> str:
        from modarm_jax.host import format_table

        rows = [("module", "Timor ID", "Timor name", "kind", "joints", "mass [kg]")]
        for m in self.imported:
            kind = m.kind + (", end-effector" if m.end_effector else "")
            rows.append(
                (m.name, m.timor_id, m.timor_name, kind, str(m.num_joints), f"{m.mass:.4g}")
            )
        out = [
            f"imported {len(self.imported)} modules from {self.source} into {self.out_dir} "
            f"(max_joints_per_module {self.max_joints_per_module}):",
            format_table(rows),
        ]
        notes = [f"  {m.name}: {n}" for m in self.imported for n in m.notes]
        if notes:
            out += ["notes:", *notes]
        if self.skipped:
            out.append(f"skipped {len(self.skipped)} unsupported modules:")
            out += [f"  {s.timor_name!r} (ID {s.timor_id}): {s.reason}" for s in self.skipped]
        else:
            out.append("skipped: none")
        return "\n".join(out)

    def __str__(self) -> str:
        return self.format()


class _Unsupported(Exception):
    """A module that cannot be represented in our convention (the message is the reason)."""


# ------------------------------------------------------------------------------ small helpers


def _as_list(x) -> list:
    if x is None:
        return []
    return list(x) if isinstance(x, list | tuple) else [x]


def _pose(value, where: str) -> np.ndarray:
    """A Timor pose (4x4 homogeneous list) as a float array with an exactly orthonormal R."""
    if value is None:
        return np.eye(4)
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _Unsupported(f"{where}: pose is not a 4x4 matrix ({value!r})") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise _Unsupported(f"{where}: pose is not a finite 4x4 matrix ({value!r})")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
        raise _Unsupported(f"{where}: pose is not a rigid transform ({T.tolist()})")
    U, _, Vt = np.linalg.svd(R)
    T = T.copy()
    T[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    T[3] = [0, 0, 0, 1]
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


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


def _num(x: float) -> str:
    x = float(x)
    return "0" if abs(x) < 1e-15 else repr(x)


def _origin(T: np.ndarray) -> str:
    xyz = " ".join(_num(v) for v in T[:3, 3])
    rpy = " ".join(_num(float(v)) for v in rpy_from_matrix(T[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


# ------------------------------------------------------------------------------ meshes


def _mesh_vertices(path: Path) -> np.ndarray | None:
    """Vertices [N,3] of an STL (binary or ASCII), OBJ or VRML file, None if unreadable."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    suffix = path.suffix.lower()
    pts: list = []
    try:
        if suffix == ".stl":
            if len(data) >= 84:
                n = int.from_bytes(data[80:84], "little")
                if len(data) == 84 + 50 * n and n > 0:
                    rec = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
                    tri = np.frombuffer(data, dtype=rec, count=n, offset=84)
                    return tri["v"].reshape(-1, 3).astype(np.float64)
            text = data.decode("ascii", "ignore")
            pts = re.findall(r"vertex\s+(\S+)\s+(\S+)\s+(\S+)", text)
        elif suffix == ".obj":
            text = data.decode("ascii", "ignore")
            pts = re.findall(r"^v\s+(\S+)\s+(\S+)\s+(\S+)", text, re.MULTILINE)
        elif suffix in (".wrl", ".vrml"):
            text = data.decode("ascii", "ignore")
            for block in re.findall(r"point\s*\[([^\]]*)\]", text):
                vals = [float(v) for v in re.findall(r"[-+0-9.eE]+", block)]
                pts += [vals[i : i + 3] for i in range(0, len(vals) - 2, 3)]
        v = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        return None
    return v if len(v) and np.all(np.isfinite(v)) else None


def _mesh_file(params: dict, base_dir: Path) -> Path | None:
    rel = re.sub(r"^package://", "", str(params.get("file", "")))
    if not rel:
        return None
    cands = [Path(rel), base_dir / rel]
    parts = Path(rel).parts
    if len(parts) > 1:
        cands.append(base_dir / Path(*parts[1:]))
    return next((p for p in cands if p.is_file()), None)


# ------------------------------------------------------------------------------ one module


@dataclass
class _Body:
    id: str
    mass: float
    com: np.ndarray  # [m] body frame
    inertia: np.ndarray  # [kg m^2] about the COM, body axes
    geoms: list  # [(kind, size, T_body_geom, Timor parameters)]
    raw_geoms: list  # Timor geometry dicts (collision)


@dataclass
class _Joint:
    id: str
    parent: str
    child: str
    type: str  # "revolute" | "fixed"
    T_pj: np.ndarray  # parent body -> joint frame (poseParent)
    T_jc: np.ndarray  # joint frame -> child body (poseChild)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = float("inf")
    velocity: float = float("inf")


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


def _connector(c: dict, where: str) -> tuple[str, np.ndarray, Connector]:
    cid = str(c.get("ID", "?"))
    gender = c.get("gender", "h")
    if gender not in GENDERS:
        raise _Unsupported(f"{where} connector {cid!r}: unknown gender {gender!r}")
    size = c.get("size", [])
    size = [size] if isinstance(size, int | float | str) else list(size or [])
    size_t = tuple(float(x) if isinstance(x, int | float) else str(x) for x in size)
    spec = Connector(type=str(c.get("type", "")), size=size_t, gender=GENDERS[gender])
    return cid, _pose(c.get("pose"), f"{where} connector {cid!r}"), spec


def _limits(j: dict, jid: str) -> tuple[float, float, float, float]:
    lim = j.get("limits")
    if not isinstance(lim, dict):
        raise _Unsupported(f"joint {jid!r}: revolute joint without limits")
    lo = lim.get("positionLower", lim.get("lower"))
    hi = lim.get("positionUpper", lim.get("upper"))
    try:
        lo, hi = float(lo), float(hi)
    except (TypeError, ValueError):
        raise _Unsupported(f"joint {jid!r}: revolute joint without position limits") from None
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise _Unsupported(f"joint {jid!r}: non-finite position limits [{lo}, {hi}] (continuous)")
    if lo >= hi:
        raise _Unsupported(f"joint {jid!r}: empty position limits lower={lo} >= upper={hi}")
    eff = float(lim.get("peakTorque", lim.get("effort", float("inf"))))
    vel = float(lim.get("velocity", float("inf")))
    return lo, hi, eff, vel


def _parse_joint(j: dict, bodies: dict) -> _Joint:
    jid = str(j.get("ID", "?"))
    parent, child = str(j.get("parent")), str(j.get("child"))
    for b in (parent, child):
        if b not in bodies:
            raise _Unsupported(f"joint {jid!r}: body {b!r} does not exist")
    jtype = str(j.get("type", "revolute"))
    if j.get("passive", False) in (True, "True", "true") or jtype.endswith("_passive"):
        raise _Unsupported(f"joint {jid!r}: passive joints are not supported")
    if jtype.startswith("prismatic"):
        raise _Unsupported(f"joint {jid!r}: prismatic joints are not supported (revolute only)")
    if jtype not in ("revolute", "revolute_active", "continuous", "fixed"):
        raise _Unsupported(f"joint {jid!r}: unknown joint type {jtype!r}")
    T_pj = _pose(j.get("poseParent", j.get("parent2joint")), f"joint {jid!r} poseParent")
    T_jc = _pose(j.get("poseChild", j.get("joint2child")), f"joint {jid!r} poseChild")
    if jtype == "fixed":
        return _Joint(jid, parent, child, "fixed", T_pj, T_jc)
    lo, hi, eff, vel = _limits(j, jid)
    return _Joint(jid, parent, child, "revolute", T_pj, T_jc, lo, hi, eff, vel)


def _parse_body(b: dict) -> _Body:
    bid = str(b.get("ID", "?"))
    mass = float(b.get("mass", 0.0))
    if not np.isfinite(mass) or mass < 0:
        raise _Unsupported(f"body {bid!r}: mass must be >= 0, got {mass}")
    com = np.asarray(b.get("r_com", [0, 0, 0]), dtype=np.float64).reshape(-1)
    inertia = np.asarray(b.get("inertia", np.zeros((3, 3))), dtype=np.float64)
    if com.shape != (3,) or inertia.shape != (3, 3):
        raise _Unsupported(f"body {bid!r}: r_com must have 3 entries and inertia be 3x3")
    inertia = 0.5 * (inertia + inertia.T)
    if mass > 0 and (
        not np.all(np.isfinite(inertia))
        or np.linalg.eigvalsh(inertia).min() < -1e-12 * max(1.0, np.abs(inertia).max())
    ):
        raise _Unsupported(f"body {bid!r}: inertia is not positive semi-definite")
    geoms = []
    for k, g in enumerate(_as_list(b.get("collision"))):
        if isinstance(g, list):  # a nested list is a composed geometry
            raise _Unsupported(f"body {bid!r}: nested (composed) collision geometry")
        gtype = str(g.get("type", "")).lower()
        par = g.get("parameters", {}) or {}
        T = _pose(g.get("pose"), f"body {bid!r} collision {k}")
        try:
            if gtype == "box":
                size: tuple = (float(par["x"]), float(par["y"]), float(par["z"]))
            elif gtype == "cylinder":
                size = (
                    float(par.get("r", par.get("radius"))),
                    float(par.get("z", par.get("length"))),
                )
            elif gtype == "sphere":
                size = (float(par["r"]),)
            elif gtype == "mesh":
                size = ()
            elif gtype in ("empty", "composed"):
                continue
            else:
                raise _Unsupported(f"body {bid!r}: unknown collision geometry type {gtype!r}")
        except (KeyError, TypeError, ValueError):
            raise _Unsupported(f"body {bid!r}: {gtype} parameters {par!r} incomplete") from None
        if size and not all(np.isfinite(s) and s > 0 for s in size):
            raise _Unsupported(f"body {bid!r}: {gtype} with non-positive size {size}")
        geoms.append((gtype, size, T, par))
    return _Body(bid, mass, com, inertia, geoms, _as_list(b.get("collision")))


def _convert(mod: dict, name: str, base_dir: Path, max_joints: int) -> _Plan:
    """Convert one Timor module to a URDF text (raises _Unsupported with the reason)."""
    header = mod.get("header") or {}
    tid, tname = str(header.get("ID", "?")), str(header.get("name", header.get("ID", "?")))
    notes: list[str] = []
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

    # ---- which connector is the input (towards the base) and which the output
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
    c_in, c_out = conns[i_in], conns[1 - i_in]
    base_mod, eef_mod = any(is_base), any(is_eef)

    # ---- the body/joint graph must be a tree; walk it from the input body
    adj: dict[str, list[_Joint]] = {b: [] for b in bodies}
    for j in joints:
        adj[j.parent].append(j)
        adj[j.child].append(j)
    if len(joints) != len(bodies) - 1:
        raise _Unsupported(
            f"{len(bodies)} bodies and {len(joints)} joints do not form a tree (closed loop or "
            "disconnected bodies)"
        )
    b_in = c_in[0]
    L: dict[str, np.ndarray] = {b_in: np.eye(4)}  # body frame in its URDF link frame
    reached_by: dict[str, tuple[_Joint, str, bool]] = {}  # body -> (joint, from body, forward)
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
    path_bodies = [c_out[0]]
    while path_bodies[-1] != b_in:
        path_bodies.append(reached_by[path_bodies[-1]][1])
    path_joints = {reached_by[b][0].id for b in path_bodies[:-1]}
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
    for b in order[1:]:
        j, _, forward = reached_by[b]
        if not forward and j.type == "revolute":
            notes.append(
                f"joint {j.id!r} is crossed from its child body (as in Timor's model: "
                "inv(poseChild) . Rz(q) . inv(poseParent))"
            )

    # ---- names
    link_names: dict[str, str] = {}
    taken = set(_RESERVED_LINKS)
    for b in order:
        link_names[b] = _unique(_snake(b) if _snake(b) not in taken else _snake(b) + "_body", taken)
    jtaken = set(_RESERVED_JOINTS)
    joint_names = {j.id: _unique(_snake(j.id), jtaken) for j in joints}

    # ---- masses (a massless module gets a placeholder so that the loader accepts it)
    total = sum(b.mass for b in bodies.values())
    if total <= 0:
        bodies[b_in].mass = PLACEHOLDER_MASS
        bodies[b_in].com = np.zeros(3)
        bodies[b_in].inertia = np.eye(3) * 0.4 * PLACEHOLDER_MASS * _PLACEHOLDER_RADIUS**2
        notes.append(
            f"massless in Timor: body {b_in!r} given a placeholder {PLACEHOLDER_MASS:g} kg"
        )
        total = PLACEHOLDER_MASS

    # ---- geometry (meshes -> boxes)
    def key_points(bid: str) -> list[np.ndarray]:
        pts = [T[:3, 3] for (b, _, T, _) in conns if b == bid]
        for j in adj[bid]:
            pts.append(j.T_pj[:3, 3] if j.parent == bid else _inv(j.T_jc)[:3, 3])
        if bodies[bid].mass > 0:
            pts.append(bodies[bid].com)
        return pts

    shapes: dict[str, list[tuple[str, tuple, np.ndarray]]] = {b: [] for b in bodies}
    for bid, body in bodies.items():
        for gtype, size, T, par in body.geoms:
            if gtype != "mesh":
                shapes[bid].append((gtype, size, T))
                continue
            fname = par.get("file", "?")
            f = _mesh_file(par, base_dir)
            v = _mesh_vertices(f) if f is not None else None
            if v is not None:
                scale = np.broadcast_to(np.asarray(par.get("scale", 1.0), np.float64), (3,))
                v = v * scale
                lo, hi = v.min(axis=0), v.max(axis=0)
                ext = np.maximum(hi - lo, 1e-3)
                shapes[bid].append(("box", tuple(ext), T @ _translation((lo + hi) / 2)))
                notes.append(
                    f"mesh {fname!r} (body {bid!r}) -> its bounding box "
                    f"{' x '.join(f'{e:.3g}' for e in ext)} m"
                )
            else:
                pts = np.asarray(key_points(bid) + [T[:3, 3]])
                lo, hi = pts.min(axis=0) - MESH_PAD, pts.max(axis=0) + MESH_PAD
                ext = hi - lo
                shapes[bid].append(("box", tuple(ext), _translation((lo + hi) / 2)))
                why = "mesh file not found" if f is None else "mesh file not readable"
                notes.append(
                    f"mesh {fname!r} (body {bid!r}) -> box {' x '.join(f'{e:.3g}' for e in ext)} m "
                    f"around the body's connectors, joints and COM padded by {MESH_PAD} m ({why})"
                )
        if not body.raw_geoms:
            notes.append(f"body {bid!r} has no collision geometry")

    # ---- URDF text
    root = "base" if base_mod else "interface_in"
    end = "tool" if eef_mod else "interface_out"
    lines = [f'<robot name="{name}">']
    lines.append(f"  <!-- imported from Timor module ID {tid!r}, name {tname!r} -->")
    lines.append(f'  <link name="{root}"/>')
    for b in order:
        body, Lb = bodies[b], L[b]
        lines.append(f'  <link name="{link_names[b]}">')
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
            for gtype, size, T in shapes[b]:
                if gtype == "box":
                    geo = f'<box size="{" ".join(_num(s) for s in size)}"/>'
                elif gtype == "cylinder":
                    geo = f'<cylinder radius="{_num(size[0])}" length="{_num(size[1])}"/>'
                else:
                    geo = f'<sphere radius="{_num(size[0])}"/>'
                lines.append(f"    <{tag}>{_origin(Lb @ T)}<geometry>{geo}</geometry></{tag}>")
        lines.append("  </link>")
    lines.append(f'  <link name="{end}"/>')
    # input: interface_in (or the world) = input connector . Rx(pi)
    T_mount = _RX_PI @ _inv(c_in[2])
    lines.append(
        f'  <joint name="mount" type="fixed"><parent link="{root}"/>'
        f'<child link="{link_names[b_in]}"/>{_origin(T_mount)}</joint>'
    )
    for b in order[1:]:
        j, a, forward = reached_by[b]
        E1, E2 = (j.T_pj, j.T_jc) if forward else (_inv(j.T_jc), _inv(j.T_pj))
        head = (
            f'  <joint name="{joint_names[j.id]}" type="{j.type}"><parent link="{link_names[a]}"/>'
            f'<child link="{link_names[b]}"/>'
        )
        if j.type == "fixed":
            lines.append(head + f"{_origin(L[a] @ E1 @ E2)}</joint>")
            continue
        lim = f'lower="{_num(j.lower)}" upper="{_num(j.upper)}"'
        if np.isfinite(j.effort):
            lim += f' effort="{_num(j.effort)}"'
        if np.isfinite(j.velocity):
            lim += f' velocity="{_num(j.velocity)}"'
        lines.append(head + f'{_origin(L[a] @ E1)}<axis xyz="0 0 1"/><limit {lim}/></joint>')
    b_out = c_out[0]
    lines.append(
        f'  <joint name="out" type="fixed"><parent link="{link_names[b_out]}"/>'
        f'<child link="{end}"/>{_origin(L[b_out] @ c_out[2])}</joint>'
    )
    lines.append("</robot>")

    rules = {}
    if not base_mod:
        rules["in"] = c_in[3]
    if not eef_mod:
        rules["out"] = c_out[3]
    return _Plan(tid, tname, base_mod, eef_mod, "\n".join(lines) + "\n", n_rev, total, rules, notes)


# ------------------------------------------------------------------------------ the library


def _read_modules(path: Path) -> list[dict]:
    data = read_json(path, LibraryError)
    mods = data.get("modules") if isinstance(data, dict) else data
    if not isinstance(mods, list) or not all(isinstance(m, dict) for m in mods):
        raise LibraryError(
            f'{path}: expected a list of modules or an object with a "modules" list (Timor '
            "modules.json)"
        )
    return mods


def import_timor(
    modules_json: str | Path,
    out_dir: str | Path,
    skip_unsupported: bool = False,
    max_joints: int = 2,
    overwrite: bool = False,
) -> ImportReport:
    """Convert every module of a Timor `modules.json` into `<out_dir>/<name>.urdf` and write
    `<out_dir>/library.json` (max_joints_per_module, connector rules, provenance).

    Modules that cannot be represented (prismatic or passive joints, not exactly two
    connectors, branching revolute joints, missing limits, more than `max_joints` revolute
    joints between the connectors, ...) raise a LibraryError naming each such module (name,
    ID, reason) before anything is written, unless skip_unsupported: then they are listed in
    report.skipped. Names: the Timor name in snake_case (the ID appended on a clash).
    overwrite: remove the *.urdf and library.json already in out_dir (else such a folder is
    refused). The written folder is loaded with load_library (report.library)."""
    src = Path(modules_json)
    out = Path(out_dir)
    mods = _read_modules(src)
    plans: list[tuple[str, _Plan]] = []
    skipped: list[SkippedModule] = []
    taken: set[str] = set()
    seen_ids: set[str] = set()
    for k, mod in enumerate(mods):
        header = mod.get("header") or {}
        tid = str(header.get("ID", f"#{k}"))
        tname = str(header.get("name", tid))
        if tid in seen_ids:
            skipped.append(SkippedModule(tid, tname, "module ID used twice"))
            continue
        seen_ids.add(tid)
        base = _snake(tname)
        name = _unique(base if base not in taken else _snake(f"{tname} {tid}"), taken)
        try:
            plans.append((name, _convert(mod, name, src.parent, max_joints)))
        except _Unsupported as e:
            taken.discard(name)
            skipped.append(SkippedModule(tid, tname, str(e)))
    if skipped and not skip_unsupported:
        lines = "; ".join(f"{s.timor_name!r} (ID {s.timor_id}): {s.reason}" for s in skipped)
        raise LibraryError(
            f"{src}: {len(skipped)} modules cannot be represented: {lines} "
            "(skip_unsupported=True / --skip-unsupported imports the others)"
        )
    if not any(p.is_base for _, p in plans):
        raise LibraryError(f"{src}: no importable base module (a connector of type 'base')")
    if not any(p.is_eef for _, p in plans):
        raise LibraryError(f"{src}: no importable end-effector (a connector of type 'eef')")

    existing = sorted(out.glob("*.urdf")) + (
        [out / "library.json"] * (out / "library.json").exists()
    )
    if existing and not overwrite:
        raise LibraryError(
            f"{out}: already holds a library ({existing[0].name}, ...); choose an empty folder "
            "or pass overwrite=True (--force) to replace its *.urdf and library.json"
        )
    out.mkdir(parents=True, exist_ok=True)
    for f in existing:
        f.unlink()
    njoints = max([1] + [p.num_joints for _, p in plans])
    manifest = {
        "max_joints_per_module": njoints,
        "connectors": {
            name: {side: c.to_json() for side, c in p.rules.items()} for name, p in plans
        },
        "imported_from": {
            "format": "Timor modules.json",
            "file": str(src),
            "modules": {name: {"ID": p.timor_id, "name": p.timor_name} for name, p in plans},
            "skipped": [
                {"ID": s.timor_id, "name": s.timor_name, "reason": s.reason} for s in skipped
            ],
        },
    }
    for name, p in plans:
        (out / f"{name}.urdf").write_text(p.urdf)
    (out / "library.json").write_text(json.dumps(manifest, indent=2) + "\n")
    lib = load_library(out)
    imported = [
        ImportedModule(
            name=name,
            timor_id=p.timor_id,
            timor_name=p.timor_name,
            kind=lib[name].kind,
            end_effector=lib[name].end_effector,
            num_joints=lib[name].num_joints,
            mass=lib[name].mass,
            notes=tuple(p.notes),
        )
        for name, p in plans
    ]
    return ImportReport(src, out, imported, skipped, njoints, lib)


# ------------------------------------------------------------------------------ CLI


def add_import_parser(subparsers) -> argparse.ArgumentParser:
    """Add the `import` sub-command (for `modarm library import`) to an argparse subparsers
    object; it sets func=cmd_import."""
    s = subparsers.add_parser(
        "import", help="convert a Timor / CoBRA modules.json into a module library folder"
    )
    s.add_argument("modules_json", help="Timor modules.json")
    s.add_argument("--out", required=True, help="library folder to write")
    s.add_argument(
        "--skip-unsupported",
        action="store_true",
        help="import the representable modules and list the others (default: refuse)",
    )
    s.add_argument(
        "--force", action="store_true", help="replace the *.urdf and library.json already in OUT"
    )
    s.set_defaults(func=cmd_import)
    return s


def cmd_import(args) -> int:
    """Run the import and print what was imported and what was skipped (and why)."""
    report = import_timor(
        args.modules_json,
        args.out,
        skip_unsupported=args.skip_unsupported,
        overwrite=getattr(args, "force", False),
    )
    print(report.format())
    return 0

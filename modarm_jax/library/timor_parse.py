"""Reading the Timor / CoBRA module format (`modules.json`): poses, bodies, joints, connectors.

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modarm_jax.library.modules import GENDERS, Connector

__all__: list[str] = []


class _Unsupported(Exception):
    """A module that cannot be represented in our convention (the message is the reason)."""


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
    try:
        eff = float(lim.get("peakTorque", lim.get("effort", float("inf"))))
        vel = float(lim.get("velocity", float("inf")))
    except (TypeError, ValueError):
        raise _Unsupported(f"joint {jid!r}: torque and velocity limits must be numbers, got "
                           f"{ {k: lim[k] for k in lim if k not in ('positionLower', 'positionUpper')} }"
                           ) from None  # fmt: skip
    if not (eff > 0 and vel >= 0):  # NaN fails too
        raise _Unsupported(f"joint {jid!r}: torque limit {eff} must be > 0, velocity {vel} >= 0")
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


def _body_inertials(b: dict, bid: str) -> tuple[float, np.ndarray, np.ndarray]:
    """A body's mass [kg], centre of mass [3] [m] and inertia [3, 3] [kg m^2], checked: numbers
    of the right shapes, mass >= 0, the inertia (with mass) symmetric positive semi-definite
    with principal moments A + B >= C."""
    raw = b.get("mass", 0.0)
    try:
        if isinstance(raw, bool):
            raise TypeError
        mass = float(raw)
        com = np.asarray(b.get("r_com", [0, 0, 0]), dtype=np.float64).reshape(-1)
        inertia = np.asarray(b.get("inertia", np.zeros((3, 3))), dtype=np.float64)
    except (TypeError, ValueError):
        raise _Unsupported(f"body {bid!r}: mass, r_com and inertia must be numbers (mass "
                           f"{raw!r})") from None  # fmt: skip
    if not np.isfinite(mass) or mass < 0:
        raise _Unsupported(f"body {bid!r}: mass must be >= 0, got {mass}")
    if com.shape != (3,) or inertia.shape != (3, 3):
        raise _Unsupported(f"body {bid!r}: r_com must have 3 entries and inertia be 3x3")
    inertia = 0.5 * (inertia + inertia.T)
    if mass > 0:
        if not (np.all(np.isfinite(inertia)) and np.all(np.isfinite(com))):
            raise _Unsupported(f"body {bid!r}: non-finite r_com or inertia")
        ev = np.linalg.eigvalsh(inertia)
        tol = 1e-12 * max(1.0, np.abs(inertia).max())
        if ev.min() < -tol:
            raise _Unsupported(f"body {bid!r}: inertia is not positive semi-definite")
        if ev[0] + ev[1] < ev[2] - tol:
            raise _Unsupported(f"body {bid!r}: inertia principal moments {ev.tolist()} break the "
                               "triangle inequality A + B >= C (no rigid body has them)")  # fmt: skip
    return mass, com, inertia


def _parse_body(b: dict) -> _Body:
    if not isinstance(b, dict):
        raise _Unsupported(f"a body must be an object, got {type(b).__name__} {b!r}")
    bid = str(b.get("ID", "?"))
    mass, com, inertia = _body_inertials(b, bid)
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

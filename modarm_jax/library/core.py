"""Module library: load module URDFs (yourdfpy), check the interface convention, validate designs.

Convention (library/README.md has the full text): a virtual link `interface_in` is the root of
every non-base module, `interface_out` is the output interface, end-effectors end in a `tool`
link; assembly makes `interface_out` of module i-1 coincide with `interface_in` of module i.
Joints on the path from the root to the output/tool are fixed or revolute with limits.
Optional connector rules in `library.json` restrict which module may follow which.
"""

from __future__ import annotations

import json
import logging
import os
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from modarm_jax.errors import DesignError, LibraryError
from modarm_jax.host import read_json
from modarm_jax.objective import NMAX

__all__ = [
    "default_library_path",
    "as_design",
    "as_designs",
    "Connector",
    "Geom",
    "LinkInfo",
    "PathJoint",
    "Module",
    "Library",
    "Design",
    "load_library",
    "load_module",
    "load_design",
    "NMAX",
]


IN_LINK, OUT_LINK, TOOL_LINK = "interface_in", "interface_out", "tool"


@dataclass(frozen=True)
class Geom:
    """A collision primitive. kind in {box, cylinder, sphere}; size: box full extents [m] (3),
    cylinder (radius, length) [m], sphere (radius,); T_seg_geom: pose in its segment frame."""

    kind: str
    size: tuple[float, ...]
    T_seg_geom: np.ndarray


@dataclass(frozen=True)
class LinkInfo:
    """One URDF link of a module, placed in the frame of its segment (see Module)."""

    name: str
    segment: int
    T_seg_link: np.ndarray
    mass: float  # [kg]
    com: np.ndarray  # [m] in the link frame
    inertia: np.ndarray  # 3x3 [kg m^2] about the COM, in the link frame
    geoms: tuple[Geom, ...]


@dataclass(frozen=True)
class PathJoint:
    """A revolute joint on the module's input->output path.

    T_seg_joint: joint frame (URDF joint origin) in the previous segment's frame; the joint's
    segment frame is the joint frame rotated by q about `axis`."""

    name: str
    T_seg_joint: np.ndarray
    axis: np.ndarray
    lower: float  # [rad]
    upper: float  # [rad]


@dataclass(frozen=True)
class Module:
    """One module. Segment 0 is the input frame (world for bases); segment s >= 1 is the frame
    after path joint s. T_seg_out is the output (or tool) frame in the last segment's frame."""

    name: str
    kind: str  # "base" | "active" | "passive"
    end_effector: bool
    mass: float  # [kg]
    path: Path
    joints: tuple[PathJoint, ...]
    links: tuple[LinkInfo, ...]
    T_seg_out: np.ndarray

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    @property
    def joint_ranges(self) -> list[tuple[float, float]]:
        return [(j.lower, j.upper) for j in self.joints]


@dataclass(frozen=True)
class Design:
    """A validated sequence of module names, base first, end-effector last (if complete)."""

    names: tuple[str, ...]
    modules: tuple[Module, ...] = field(repr=False)

    @property
    def num_joints(self) -> int:
        return sum(m.num_joints for m in self.modules)

    @property
    def mass(self) -> float:
        """Total mass [kg]."""
        return float(sum(m.mass for m in self.modules))

    @property
    def complete(self) -> bool:
        return bool(self.modules) and self.modules[-1].end_effector

    def to_json(self) -> dict:
        return {"modules": list(self.names)}

    def __len__(self) -> int:
        return len(self.names)


GENDERS = {"m": "m", "male": "m", "f": "f", "female": "f", "h": "h", "hermaphroditic": "h"}


@dataclass(frozen=True)
class Connector:
    """One interface of a module for the connector rules (Timor's connector: type, size, gender).

    Two connectors fit when type and size are equal and the genders pair: m-f, f-m or h-h
    (the rule of timor-python's `Connector.connects` / `Gender.connects`). size is a tuple of
    numbers (or strings) compared exactly, e.g. (0.08,) for an 80 mm flange."""

    type: str = ""
    size: tuple = ()
    gender: str = "h"  # "m" | "f" | "h"

    def fits(self, other: Connector) -> bool:
        if self.type != other.type or self.size != other.size:
            return False
        if "h" in (self.gender, other.gender):
            return self.gender == other.gender
        return self.gender != other.gender

    def to_json(self) -> dict:
        return {"type": self.type, "size": list(self.size), "gender": self.gender}

    def __str__(self) -> str:
        return f"type {self.type!r} size {list(self.size)} gender {self.gender!r}"


@dataclass(frozen=True)
class Library:
    """A set of modules loaded from a folder of URDF files.

    connectors: optional connector rules, module name -> {"in": Connector, "out": Connector};
    a module (or side) without an entry fits anything, so a library without rules allows every
    pair (the kind rules of `design` still apply)."""

    path: Path
    modules: tuple[Module, ...]
    max_joints_per_module: int = 1
    connectors: dict[str, dict[str, Connector]] = field(default_factory=dict, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "_by_name", {m.name: m for m in self.modules})

    @property
    def has_connector_rules(self) -> bool:
        return bool(self.connectors)

    def can_follow(self, prev_name: str, next_name: str) -> bool:
        """True when module `next_name` may be attached after `prev_name` by the connector
        rules (True for every pair without rules; kinds are not checked here)."""
        _ = self[prev_name], self[next_name]  # unknown names raise DesignError
        out = self.connectors.get(prev_name, {}).get("out")
        inp = self.connectors.get(next_name, {}).get("in")
        return out is None or inp is None or out.fits(inp)

    @cached_property
    def follow_matrix(self) -> np.ndarray:
        """[M, M] bool (read-only), library order: [i, j] True when module j may be attached
        after module i by the connector rules (all True without rules)."""
        names = self.names
        F = np.ones((len(names), len(names)), bool)
        if self.connectors:
            for i, a in enumerate(names):
                for j, b in enumerate(names):
                    F[i, j] = self.can_follow(a, b)
        F.setflags(write=False)
        return F

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.modules]

    def __getitem__(self, name: str) -> Module:
        try:
            return self._by_name[name]  # type: ignore[attr-defined]
        except KeyError:
            raise DesignError(
                f"unknown module name {name!r}; library {self.path} has: {', '.join(self.names)}"
            ) from None

    def index(self, name: str) -> int:
        return self.names.index(self[name].name)

    def design(self, names: Sequence[str] | str, complete: bool = True) -> Design:
        """Validate a module sequence: base first, no second base, nothing after an
        end-effector, at most NMAX modules; `complete` also requires an end-effector last."""
        if isinstance(names, str):
            raise DesignError(f"design must be a list of module names, got the string {names!r}")
        names = tuple(names)
        if not names:
            raise DesignError("design is empty: it must start with a base module")
        if len(names) > NMAX:
            raise DesignError(f"design has {len(names)} modules, more than Nmax={NMAX}")
        mods = tuple(self[n] for n in names)
        if mods[0].kind != "base":
            raise DesignError(
                f"design must start with a base module, but module 0 is {names[0]!r} "
                f"(kind {mods[0].kind!r})"
            )
        for i, m in enumerate(mods[1:], start=1):
            if m.kind == "base":
                raise DesignError(f"design has a second base module {m.name!r} at position {i}")
            if mods[i - 1].end_effector:
                raise DesignError(
                    f"design has module {m.name!r} at position {i} after the end-effector "
                    f"{mods[i - 1].name!r}"
                )
        if complete and not mods[-1].end_effector:
            raise DesignError(
                f"design does not end with an end-effector (last module {names[-1]!r})"
            )
        for i in range(1, len(names)):
            if not self.can_follow(names[i - 1], names[i]):
                out = self.connectors[names[i - 1]]["out"]
                inp = self.connectors[names[i]]["in"]
                raise DesignError(
                    f"module {names[i]!r} at position {i} cannot follow {names[i - 1]!r}: the "
                    f"output connector of {names[i - 1]!r} ({out}) does not fit the input "
                    f"connector of {names[i]!r} ({inp}); connectors fit when type and size are "
                    "equal and the genders pair m-f or h-h"
                )
        return Design(names=names, modules=mods)


# ----------------------------------------------------------------------------------- loading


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
    try:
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
    """Load one module URDF and check the interface convention; raises LibraryError."""
    path = Path(path)
    urdf = _load_urdf(path)
    robot = urdf.robot
    name = path.stem  # the file name is the module name (robot name is informational)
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
    roots = [n for n in links if n not in child_joint]
    if len(roots) != 1:
        raise _err(path, "link", f"expected one root link, found {roots}")
    root = roots[0]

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
    end_link = OUT_LINK if has_out else TOOL_LINK

    # Path from root to end link.
    chain_links = [end_link]
    while chain_links[-1] != root:
        chain_links.append(child_joint[chain_links[-1]].parent)
    chain_links.reverse()
    path_joint_names = {child_joint[lk].name for lk in chain_links[1:]}

    for j in robot.joints:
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
            axis = np.asarray(j.axis if j.axis is not None else (1, 0, 0), dtype=np.float64)
            if not np.all(np.isfinite(axis)) or np.linalg.norm(axis) < 1e-9:
                raise _err(path, elem, f"invalid axis {axis.tolist()}")
            if j.name not in path_joint_names and has_out:
                raise _err(
                    path,
                    elem,
                    f"revolute joint off the {IN_LINK!r}->{OUT_LINK!r} path (only end-effectors"
                    " may carry such joints, e.g. gripper fingers)",
                )
    n_path_rev = [child_joint[lk] for lk in chain_links[1:] if child_joint[lk].type == "revolute"]
    if len(n_path_rev) > max_joints:
        raise _err(
            path,
            f"joint {n_path_rev[1].name!r}",
            f"{len(n_path_rev)} revolute joints on the path ({', '.join(j.name for j in n_path_rev)}),"
            f" more than max_joints_per_module={max_joints} (set it in library.json)",
        )

    # Masses.
    total_mass = 0.0
    for lk in robot.links:
        if lk.inertial is None:
            continue
        m = lk.inertial.mass
        if m is None or not np.isfinite(m) or m <= 0:
            raise _err(path, f"link {lk.name!r} inertial mass", f"must be > 0, got {m}")
        I = np.asarray(lk.inertial.inertia if lk.inertial.inertia is not None else np.zeros((3, 3)))
        ev = np.linalg.eigvalsh(0.5 * (I + I.T))
        if ev.min() < -1e-12 or not np.all(np.isfinite(I)):
            raise _err(
                path, f"link {lk.name!r} inertia", f"not positive semi-definite: {I.tolist()}"
            )
        total_mass += float(m)
    if total_mass <= 0:
        raise _err(path, "inertial", "module has zero total mass (no link has an <inertial>)")

    # Place links in segment frames. Segment index of a link = path joints above it.
    seg_of: dict[str, int] = {root: 0}
    T_seg: dict[str, np.ndarray] = {root: np.eye(4)}
    path_joints: list[PathJoint] = []
    order = _topological(root, robot.joints)
    for j in order:
        T_parent = T_seg[j.parent]
        T_joint = T_parent @ _origin(j.origin)
        if j.type == "revolute" and j.name in path_joint_names:
            axis = np.asarray(j.axis if j.axis is not None else (1, 0, 0), dtype=np.float64)
            axis = axis / np.linalg.norm(axis)
            path_joints.append(PathJoint(j.name, T_joint, axis, j.limit.lower, j.limit.upper))
            seg_of[j.child] = seg_of[j.parent] + 1
            T_seg[j.child] = np.eye(4)
        else:
            if j.type == "revolute":  # off-path joint (gripper finger): rest at 0 within limits
                q0 = float(np.clip(0.0, j.limit.lower, j.limit.upper))
                axis = np.asarray(j.axis if j.axis is not None else (1, 0, 0), dtype=np.float64)
                T_joint = T_joint @ _revolute_rot(axis, q0)
            seg_of[j.child] = seg_of[j.parent]
            T_seg[j.child] = T_joint

    infos = []
    for lk in robot.links:
        geoms = []
        for c in lk.collisions:
            g = c.geometry
            T = T_seg[lk.name] @ _origin(c.origin)
            elem = f"link {lk.name!r} collision"
            if g.box is not None:
                size = tuple(float(s) for s in g.box.size)
                geoms.append(Geom("box", size, T))
            elif g.cylinder is not None:
                geoms.append(
                    Geom("cylinder", (float(g.cylinder.radius), float(g.cylinder.length)), T)
                )
            elif g.sphere is not None:
                geoms.append(Geom("sphere", (float(g.sphere.radius),), T))
            else:
                raise _err(
                    path, elem, "only box, cylinder and sphere collision geometry is supported"
                )
            if min(geoms[-1].size) <= 0:
                raise _err(path, elem, f"non-positive size {geoms[-1].size}")
        if lk.inertial is not None:
            To = _origin(lk.inertial.origin)
            I_local = np.asarray(
                lk.inertial.inertia if lk.inertial.inertia is not None else np.zeros((3, 3))
            )
            infos.append(
                LinkInfo(
                    lk.name,
                    seg_of[lk.name],
                    T_seg[lk.name],
                    float(lk.inertial.mass),
                    To[:3, 3].copy(),
                    To[:3, :3] @ I_local @ To[:3, :3].T,
                    tuple(geoms),
                )
            )
        else:
            infos.append(
                LinkInfo(
                    lk.name,
                    seg_of[lk.name],
                    T_seg[lk.name],
                    0.0,
                    np.zeros(3),
                    np.zeros((3, 3)),
                    tuple(geoms),
                )
            )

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


def _parse_connector(manifest: Path, where: str, spec) -> Connector:
    if not isinstance(spec, dict):
        raise LibraryError(f"{manifest}: {where}: must be an object, got {spec!r}")
    unknown = sorted(set(spec) - {"type", "size", "gender"})
    if unknown:
        raise LibraryError(f"{manifest}: {where}: unknown keys {unknown} (type, size, gender)")
    ctype = spec.get("type", "")
    if not isinstance(ctype, str):
        raise LibraryError(f"{manifest}: {where}.type: must be a string, got {ctype!r}")
    size = spec.get("size", [])
    if isinstance(size, int | float) and not isinstance(size, bool):
        size = [size]
    if not isinstance(size, list) or not all(
        isinstance(x, int | float | str) and not isinstance(x, bool) for x in size
    ):
        raise LibraryError(
            f"{manifest}: {where}.size: must be a list of numbers or strings, got {size!r}"
        )
    gender = spec.get("gender", "h")
    if gender not in GENDERS:
        raise LibraryError(
            f"{manifest}: {where}.gender: must be one of m, f, h (male, female, "
            f"hermaphroditic), got {gender!r}"
        )
    size_t = tuple(float(x) if isinstance(x, int | float) else x for x in size)
    return Connector(type=ctype, size=size_t, gender=GENDERS[gender])


def _parse_connectors(manifest: Path, data, modules: Sequence[Module]) -> dict:
    """The optional "connectors" section of library.json: {module name: {"in": {...},
    "out": {...}}} with each side {"type": str, "size": [numbers], "gender": "m"|"f"|"h"}."""
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise LibraryError(f"{manifest}: connectors: must be an object keyed by module name")
    by_name = {m.name: m for m in modules}
    rules: dict[str, dict[str, Connector]] = {}
    for name, sides in data.items():
        where = f"connectors.{name}"
        if name not in by_name:
            raise LibraryError(
                f"{manifest}: {where}: no module {name!r} in the library "
                f"(modules: {', '.join(sorted(by_name))})"
            )
        if not isinstance(sides, dict) or not set(sides) <= {"in", "out"}:
            raise LibraryError(
                f'{manifest}: {where}: must be an object with "in" and/or "out", got {sides!r}'
            )
        m = by_name[name]
        if "in" in sides and m.kind == "base":
            raise LibraryError(f"{manifest}: {where}.in: {name!r} is a base (no input interface)")
        if "out" in sides and m.end_effector:
            raise LibraryError(
                f"{manifest}: {where}.out: {name!r} is an end-effector (no output interface)"
            )
        rules[name] = {k: _parse_connector(manifest, f"{where}.{k}", v) for k, v in sides.items()}
    return rules


def load_library(path: str | Path = "library") -> Library:
    """Load every `*.urdf` in a folder (plus an optional `library.json` with settings such as
    {"max_joints_per_module": 2} and connector rules, see `_parse_connectors` and
    library/README.md); raises LibraryError naming file, element and value."""
    path = Path(path)
    if not path.is_dir():
        raise LibraryError(f"{path}: library folder does not exist")
    settings: dict = {}
    manifest = path / "library.json"
    if manifest.exists():
        try:
            settings = json.loads(manifest.read_text())
        except json.JSONDecodeError as e:
            raise LibraryError(f"{manifest}: broken JSON ({e})") from None
        if not isinstance(settings, dict):
            raise LibraryError(
                f"{manifest}: must hold a JSON object, got {type(settings).__name__}"
            )
    max_joints = settings.get("max_joints_per_module", 1)
    if not isinstance(max_joints, int) or max_joints < 1:
        raise LibraryError(
            f"{manifest}: max_joints_per_module must be an integer >= 1, got {max_joints!r}"
        )
    files = sorted(path.glob("*.urdf"))
    if not files:
        raise LibraryError(f"{path}: no *.urdf module files in the library folder")
    modules = [load_module(f, max_joints=max_joints) for f in files]
    seen: dict[str, Path] = {}
    for m in modules:
        if m.name in seen:
            raise LibraryError(f"{m.path}: robot name {m.name!r} already used by {seen[m.name]}")
        seen[m.name] = m.path
    if not any(m.kind == "base" for m in modules):
        raise LibraryError(f"{path}: the library has no base module (a URDF without {IN_LINK!r})")
    if not any(m.end_effector for m in modules):
        raise LibraryError(
            f"{path}: the library has no end-effector (a URDF with a {TOOL_LINK!r} link)"
        )
    connectors = _parse_connectors(manifest, settings.get("connectors"), modules)
    return Library(
        path=path, modules=tuple(modules), max_joints_per_module=max_joints, connectors=connectors
    )


def load_design(path: str | Path, library: Library) -> Design:
    """Read a design file {"modules": [names...]} and validate it against the library."""
    path = Path(path)
    data = read_json(path, DesignError)
    if isinstance(data, list):
        names = data
    elif isinstance(data, dict) and isinstance(data.get("modules"), list):
        names = data["modules"]
    else:
        raise DesignError(f'{path}: field "modules" must be a list of module names')
    try:
        return library.design(names)
    except DesignError as e:
        raise DesignError(f"{path}: modules: {e}") from None


def default_library_path() -> Path:
    """$MODARM_LIBRARY, else the bundled library/ next to the package, else ./library."""
    env = os.environ.get("MODARM_LIBRARY")
    if env:
        return Path(env)
    bundled = Path(__file__).resolve().parents[2] / "library"
    return bundled if bundled.is_dir() else Path("library")


def as_design(library: Library, design) -> Design:
    """A Design as it is, or the library's design of a sequence of module names."""
    return design if isinstance(design, Design) else library.design(design)


def as_designs(library: Library, designs) -> list[Design]:
    """Accept a Design, a list of names, or a list of either."""
    if isinstance(designs, Design):
        return [designs]
    if isinstance(designs, Sequence) and designs and all(isinstance(n, str) for n in designs):
        return [library.design(designs)]
    out = []
    for d in designs:
        out.append(d if isinstance(d, Design) else library.design(d))
    if not out:
        raise DesignError("evaluate: no designs given")
    return out

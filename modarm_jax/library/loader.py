"""Library folders: the Library (modules plus connector rules, design validation), loading a
folder of module URDFs with its optional `library.json`, design files and design coercion.

Optional connector rules in `library.json` restrict which module may follow which.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from modarm_jax.errors import DesignError, LibraryError
from modarm_jax.host import as_path, check_instance, check_int, read_json
from modarm_jax.library.modules import GENDERS, IN_LINK, TOOL_LINK, Connector, Design, Module
from modarm_jax.library.urdf import load_module
from modarm_jax.objective import NMAX

__all__ = [
    "default_library_path",
    "as_design",
    "as_designs",
    "Library",
    "load_library",
    "load_design",
]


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
        if not isinstance(names, Sequence):
            raise DesignError(f"design must be a list of module names, got {names!r}")
        names = tuple(names)
        for i, n in enumerate(names):
            if not isinstance(n, str):
                raise DesignError(f"design: modules[{i}]: expected a module name (a string), "
                                  f"got {n!r}")  # fmt: skip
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


MANIFEST_KEYS = ("max_joints_per_module", "connectors", "imported_from")  # library.json fields


def _check_robot_names(modules: Sequence[Module]) -> None:
    """Two files declaring one <robot name> are refused; a robot name that differs from its
    file's name (the module's name) is reported once per load."""
    seen: dict[str, Path] = {}
    for m in modules:
        robot = m.robot_name or m.name
        if robot in seen:
            raise LibraryError(f"{m.path}: robot name {robot!r} already declared by {seen[robot]}")
        seen[robot] = m.path
        if robot != m.name:
            logging.getLogger("modarm_jax.library").warning(
                "%s: <robot name=%r> differs from the file name: the module is called %r",
                m.path, robot, m.name,
            )  # fmt: skip


def load_library(path: str | Path = "library") -> Library:
    """Load every `*.urdf` in a folder (plus an optional `library.json` with settings such as
    {"max_joints_per_module": 2} and connector rules, see `_parse_connectors` and
    library/README.md); raises LibraryError naming file, element and value."""
    path = as_path("library", path, LibraryError)
    if not path.is_dir():
        raise LibraryError(f"{path}: library folder does not exist")
    settings: dict = {}
    manifest = path / "library.json"
    if manifest.exists():
        settings = read_json(manifest, LibraryError)
        if not isinstance(settings, dict):
            raise LibraryError(
                f"{manifest}: must hold a JSON object, got {type(settings).__name__}"
            )
        unknown = sorted(set(settings) - set(MANIFEST_KEYS))
        if unknown:
            raise LibraryError(f"{manifest}: unknown field {unknown[0]!r} (known: "
                               f"{', '.join(MANIFEST_KEYS)})")  # fmt: skip
    field = f"{manifest}: max_joints_per_module"
    max_joints = check_int(field, settings.get("max_joints_per_module", 1), 1, error=LibraryError)
    files = sorted(path.glob("*.urdf"))
    if not files:
        raise LibraryError(f"{path}: no *.urdf module files in the library folder")
    modules = [load_module(f, max_joints=max_joints) for f in files]
    _check_robot_names(modules)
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
    check_instance("library", library, Library, DesignError)
    path = as_path("path", path, DesignError)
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
    check_instance("library", library, Library, DesignError)
    return design if isinstance(design, Design) else library.design(design)


def as_designs(library: Library, designs) -> list[Design]:
    """Accept a Design, a list of names, or a list of either."""
    check_instance("library", library, Library, DesignError)
    if isinstance(designs, Design):
        return [designs]
    if not isinstance(designs, Sequence) or isinstance(designs, str):
        raise DesignError(f"designs: expected a Design, a list of module names or a list of "
                          f"them, got {type(designs).__name__} {designs!r}")  # fmt: skip
    if designs and all(isinstance(n, str) for n in designs):
        return [library.design(designs)]
    out = []
    for d in designs:
        out.append(d if isinstance(d, Design) else library.design(d))
    if not out:
        raise DesignError("evaluate: no designs given")
    return out

"""Checks of one module URDF's tree and numbers before anything uses them: the links form one
tree (one root, one parent joint per link, every link reached from the root: no cycle); every
number the loader reads is finite and in a sane range (the limits below, listed in
library/README.md); every inertia is physical (symmetric, positive semi-definite, principal
moments obeying the triangle inequality A + B >= C). Each failure is a LibraryError naming the
file, the element and the value. A link with collision geometry but no <inertial> (it weighs
nothing) is reported as a warning."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from modarm_jax.errors import LibraryError

__all__ = ["MAX_LENGTH", "MAX_MASS", "MAX_ANGLE", "MAX_EFFORT", "check_tree", "check_numbers"]

MAX_LENGTH = 10.0  # [m]: any origin's offset, geom size or centre of mass
MAX_MASS = 1000.0  # [kg] per link
MAX_ANGLE = 4 * np.pi  # [rad]: |joint limit|
MAX_EFFORT = 1e5  # [N m]
_INERTIA_TOL = 1e-9  # [kg m^2]: rounding allowed in the PSD and triangle tests


def _err(path: Path, element: str, msg: str) -> LibraryError:
    return LibraryError(f"{path}: {element}: {msg}")


def check_tree(path: Path, links: Iterable[str], joints: Iterable) -> None:
    """One parent joint per link, one root, every link reached from it (no cycle)."""
    names = list(links)
    parent: dict[str, str] = {}
    children: dict[str, list[str]] = {}
    for j in joints:
        if j.child in parent:
            raise _err(path, f"joint {j.name!r}", f"link {j.child!r} already has the parent "
                       f"joint {parent[j.child]!r}: a module's links must form a tree")  # fmt: skip
        parent[j.child] = j.name
        children.setdefault(j.parent, []).append(j.child)
    roots = [n for n in names if n not in parent]
    if len(roots) != 1:
        raise _err(path, "link", f"expected one root link, found {roots}")
    seen, stack = {roots[0]}, [roots[0]]
    while stack:
        for c in children.get(stack.pop(), []):
            if c not in seen:
                seen.add(c)
                stack.append(c)
    cut_off = [n for n in names if n not in seen]
    if cut_off:
        raise _err(path, f"link {cut_off[0]!r}", f"not reached from the root link {roots[0]!r} "
                   "(its joints form a cycle)")  # fmt: skip


def _check_origin(path: Path, element: str, T) -> None:
    if T is None:
        return
    T = np.asarray(T, np.float64)
    if not np.all(np.isfinite(T)):
        raise _err(path, f"{element} origin", f"non-finite value in {T[:3].tolist()}")
    off = float(np.linalg.norm(T[:3, 3]))
    if off > MAX_LENGTH:
        raise _err(path, f"{element} origin", f"xyz {T[:3, 3].tolist()} is {off:g} m from the "
                   f"frame, more than {MAX_LENGTH:g} m")  # fmt: skip


def _check_joint(path: Path, j) -> None:
    elem = f"joint {j.name!r}"
    _check_origin(path, elem, j.origin)
    lim = j.limit
    if j.type == "revolute" and lim is not None and lim.lower is not None:
        for name in ("lower", "upper"):
            v = getattr(lim, name)
            if v is not None and np.isfinite(v) and abs(v) > MAX_ANGLE:
                raise _err(path, elem, f"limit {name}={v} rad is more than {MAX_ANGLE:.4g} rad")
        effort = getattr(lim, "effort", None)
        if effort is not None and np.isfinite(effort) and effort > MAX_EFFORT:
            raise _err(path, elem, f"effort={effort} N m is more than {MAX_EFFORT:g}")


def _check_inertial(path: Path, lk) -> None:
    elem = f"link {lk.name!r} inertial"
    _check_origin(path, elem, lk.inertial.origin)
    m = lk.inertial.mass
    if m is not None and np.isfinite(m) and m > MAX_MASS:
        raise _err(path, f"{elem} mass", f"{m} kg is more than {MAX_MASS:g} kg")
    if lk.inertial.inertia is None:
        return
    I = np.asarray(lk.inertial.inertia, np.float64)
    if not np.all(np.isfinite(I)):
        raise _err(path, f"{elem} inertia", f"non-finite value in {I.tolist()}")
    ev = np.linalg.eigvalsh(0.5 * (I + I.T))
    if ev[0] < -_INERTIA_TOL:
        raise _err(path, f"{elem} inertia", f"not positive semi-definite: {I.tolist()}")
    if ev[0] + ev[1] < ev[2] - _INERTIA_TOL:
        raise _err(path, f"{elem} inertia", f"principal moments {ev.tolist()} break the "
                   "triangle inequality A + B >= C: no rigid body has them")  # fmt: skip


def _check_collisions(path: Path, lk) -> None:
    elem = f"link {lk.name!r} collision"
    for c in lk.collisions:
        _check_origin(path, elem, c.origin)
        g = c.geometry
        if g.box is not None:
            size = [float(s) for s in g.box.size]
        elif g.cylinder is not None:
            size = [float(g.cylinder.radius), float(g.cylinder.length)]
        elif g.sphere is not None:
            size = [float(g.sphere.radius)]
        else:
            continue  # the loader names unsupported geometry
        if not all(np.isfinite(s) and 0 < s <= MAX_LENGTH for s in size):
            raise _err(path, elem, f"size {size}: every size must be a finite number in "
                       f"(0, {MAX_LENGTH:g}] m")  # fmt: skip


def check_numbers(path: Path, robot) -> tuple[str, ...]:
    """Every joint's, link's and collision's numbers (see the module docstring); returns the
    warnings (without the file: a cached module may sit at another path)."""
    warnings = []
    for j in robot.joints:
        _check_joint(path, j)
    for lk in robot.links:
        if lk.inertial is not None:
            _check_inertial(path, lk)
        elif lk.collisions:
            warnings.append(f"link {lk.name!r}: collision geometry but no <inertial>: the link "
                            "weighs nothing")  # fmt: skip
        _check_collisions(path, lk)
    return tuple(warnings)

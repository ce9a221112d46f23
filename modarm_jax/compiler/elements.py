"""XML element helpers shared by the MJCF and URDF writers: number formatting (17 significant
digits, so values round-trip), poses, collision geoms, inertials, the model root and obstacles."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from modarm_jax.compiler.mj import mujoco
from modarm_jax.kinematics import mjcf_size
from modarm_jax.library import Geom, Module

_RGBA = ["0.55 0.6 0.7 1", "0.85 0.45 0.2 1", "0.3 0.3 0.35 1"]


def fmt(v) -> str:
    """Numbers as space-separated text with 17 significant digits."""
    return " ".join(f"{float(x):.17g}" for x in np.ravel(v))


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def pose_attrs(el: ET.Element, T: np.ndarray) -> None:
    """Set the MJCF `pos` and `quat` of an element from a 4x4 transform."""
    el.set("pos", fmt(T[:3, 3]))
    el.set("quat", fmt(_quat(T[:3, :3])))


def module_rgba(module: Module) -> str:
    """Geom colour by module kind (passive, active, base)."""
    return _RGBA[{"passive": 0, "active": 1, "base": 2}[module.kind]]


def geom_element(parent: ET.Element, geom: Geom, T: np.ndarray, name: str, rgba: str) -> None:
    """Add a collision geom at pose T; MJCF sizes are half-extents (box) and half-length
    (cylinder)."""
    el = ET.SubElement(parent, "geom", name=name, type=geom.kind, rgba=rgba)
    el.set("size", fmt(mjcf_size(geom.kind, geom.size)))
    pose_attrs(el, T)


def inertial_element(mass: float, com: np.ndarray, inertia: np.ndarray) -> ET.Element:
    """An MJCF `inertial` (mass [kg], centre of mass [m], inertia symmetrised, [kg m^2])."""
    I = 0.5 * (inertia + inertia.T)
    el = ET.Element("inertial", pos=fmt(com), mass=f"{mass:.17g}")
    el.set("fullinertia", fmt([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))
    return el


def mujoco_root(name: str) -> tuple[ET.Element, ET.Element]:
    """The `mujoco` root (radians, autolimits, gravity) and its `worldbody`."""
    root = ET.Element("mujoco", model=name)
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", gravity="0 0 -9.81")
    world = ET.SubElement(root, "worldbody")
    return root, world


def add_obstacles(world: ET.Element, obstacles: np.ndarray | None) -> None:
    """Static box geoms `obstacleNNN` for a [K, 2, 3] array of boxes (lo, hi) [m]."""
    if obstacles is None:
        return
    for i, (lo, hi) in enumerate(np.asarray(obstacles, dtype=np.float64)):
        ET.SubElement(
            world,
            "geom",
            name=f"obstacle{i:03d}",
            type="box",
            pos=fmt((lo + hi) / 2),
            size=fmt((hi - lo) / 2),
            rgba="0.9 0.5 0.1 0.6",
        )


def to_string(root: ET.Element) -> str:
    """Indented XML text of a tree, ending in a newline."""
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def torque_limit_attrs(effort: float) -> dict[str, str]:
    """A hinge's MJCF torque limit from a URDF effort [N m] (none when it is not given)."""
    if not np.isfinite(effort):
        return {}
    return {"actuatorfrcrange": f"{-effort:.17g} {effort:.17g}", "actuatorfrclimited": "true"}

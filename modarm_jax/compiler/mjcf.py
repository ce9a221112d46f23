"""The full MJCF model of a design (`design_mjcf`, `write_mjcf`): one body per URDF link, joints
with their original axes, masses and inertias, collision geoms and a `tool` site; hinges in
chain order (= the order of q). `module_mjcf` is the same for one module at the origin.

The compact slot model that the chain arrays are read from is in `template`.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from modarm_jax.compiler.elements import (
    add_obstacles,
    fmt,
    geom_element,
    inertial_element,
    module_rgba,
    mujoco_root,
    pose_attrs,
    to_string,
    torque_limit_attrs,
)
from modarm_jax.compiler.placement import (
    PlacedDesign,
    PlacedLink,
    assemble,
    geom_in_link,
    link_body_name,
)
from modarm_jax.library import Design, Module

__all__ = ["module_mjcf", "design_mjcf", "write_mjcf"]


def _add_link_body(parent: ET.Element, pl: PlacedLink, T: np.ndarray) -> ET.Element:
    body = ET.SubElement(parent, "body", name=link_body_name(pl))
    pose_attrs(body, T)
    lk = pl.link
    if lk.mass > 0:
        body.append(inertial_element(lk.mass, lk.com, lk.inertia))
    for k, g in enumerate(lk.geoms):
        geom_element(
            body, g, geom_in_link(pl, g), f"{body.get('name')}__g{k}", module_rgba(pl.module)
        )
    return body


def _add_frame_bodies(world: ET.Element, asm: PlacedDesign) -> dict[int, ET.Element]:
    """Nested bodies `frameKK`, one per joint, each holding its hinge; {frame index: body}."""
    frame_body = {0: world}
    parent = world
    for k, pj in enumerate(asm.joints, start=1):
        jb = ET.SubElement(parent, "body", name=f"frame{k:02d}")
        pose_attrs(jb, pj.T_prev_joint)
        ET.SubElement(
            jb,
            "joint",
            name=pj.name,
            type="hinge",
            axis=fmt(pj.axis),
            range=f"{pj.lower:.17g} {pj.upper:.17g}",
            limited="true",
            **torque_limit_attrs(pj.effort),
        )
        frame_body[k] = jb
        parent = jb
    return frame_body


def design_mjcf(
    design: Design, obstacles: np.ndarray | None = None, model_name: str = "arm"
) -> str:
    """Full MJCF of an assembled design: link bodies, hinges with original axes, `tool` site.

    obstacles: optional [K, 2, 3] array of axis-aligned boxes (lo, hi) [m] added as static geoms.
    """
    asm = assemble(design)
    root, world = mujoco_root(model_name)
    # one body per global frame holds the hinge; links of that segment are its children.
    frame_body = _add_frame_bodies(world, asm)
    for pl in asm.links:
        _add_link_body(frame_body[pl.frame], pl, pl.T_frame_link)
    site = ET.SubElement(
        frame_body[asm.num_joints], "site", name="tool", size="0.01", rgba="0 1 0 1"
    )
    pose_attrs(site, asm.T_last_tool)
    add_obstacles(world, obstacles)
    return to_string(root)


def module_mjcf(module: Module) -> str:
    """MJCF of a single module at the origin (input frame = world), joints at 0 free to move."""
    single = Design(names=(module.name,), modules=(module,))
    return design_mjcf(single, model_name=module.name)


def write_mjcf(design: Design, path: str | Path, obstacles: np.ndarray | None = None) -> Path:
    """Write the full MJCF of a design (site `tool`, hinges in chain order = order of q)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(design_mjcf(design, obstacles=obstacles))
    return path

"""A design placed in frames: every joint and link of its modules in the global frame after the
preceding joint (frame 0 = world, frame k = after joint k), in chain order. The full MJCF, the
template MJCF and the URDF export are all written from this placement."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modarm_jax.library import Design, Geom, LinkInfo, Module

__all__ = ["assemble", "PlacedDesign"]


@dataclass
class PlacedLink:
    """One URDF link of module `module_index`, posed in global frame `frame`."""

    module_index: int
    module: Module
    link: LinkInfo
    frame: int  # global frame index (0 = world, k = after joint k)
    T_frame_link: np.ndarray


@dataclass
class PlacedJoint:
    """One actuated joint: its pose in the frame after the previous joint, axis and limits."""

    name: str
    T_prev_joint: np.ndarray  # in global frame k-1 (frame after the previous joint)
    axis: np.ndarray
    lower: float
    upper: float
    effort: float = float("inf")  # torque limit [N m] (inf: not given)


@dataclass
class PlacedDesign:
    """A design unrolled into global frames: joints in chain order and every link placed."""

    joints: list[PlacedJoint]
    links: list[PlacedLink]
    T_last_tool: np.ndarray  # tool frame in the frame after the last joint
    mass: float

    @property
    def num_joints(self) -> int:
        return len(self.joints)


def link_body_name(pl: PlacedLink) -> str:
    """Unique name of a placed link: `mII_<module>__<link>` (II = module index in the design)."""
    return f"m{pl.module_index:02d}_{pl.module.name}__{pl.link.name}"


def geom_in_link(pl: PlacedLink, g: Geom) -> np.ndarray:
    """Geom pose in the link body's frame (Geom poses are stored in the segment frame)."""
    T_seg_link = pl.link.T_seg_link
    return np.linalg.inv(T_seg_link) @ g.T_seg_geom


def assemble(design: Design) -> PlacedDesign:
    """Chain the modules: output frame of module i-1 = input frame of module i."""
    joints: list[PlacedJoint] = []
    links: list[PlacedLink] = []
    g = 0  # current global frame
    T_cur = np.eye(4)  # current module's input frame in global frame g
    for i, m in enumerate(design.modules):
        seg_T = {0: T_cur}
        seg_g = {0: g}
        for s, pj in enumerate(m.joints, start=1):
            joints.append(
                PlacedJoint(
                    name=f"m{i:02d}_{m.name}__{pj.name}",
                    T_prev_joint=seg_T[s - 1] @ pj.T_seg_joint,
                    axis=pj.axis,
                    lower=pj.lower,
                    upper=pj.upper,
                    effort=pj.effort,
                )
            )
            g += 1
            seg_T[s], seg_g[s] = np.eye(4), g
        for lk in m.links:
            pl = PlacedLink(i, m, lk, seg_g[lk.segment], seg_T[lk.segment] @ lk.T_seg_link)
            links.append(pl)
        T_cur = seg_T[len(m.joints)] @ m.T_seg_out
    return PlacedDesign(joints=joints, links=links, T_last_tool=T_cur, mass=design.mass)

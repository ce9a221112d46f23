"""The library's data model: collision primitives, links, path joints, modules, designs and
connectors.

Convention (library/README.md has the full text): a virtual link `interface_in` is the root of
every non-base module, `interface_out` is the output interface, end-effectors end in a `tool`
link; assembly makes `interface_out` of module i-1 coincide with `interface_in` of module i.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from modarm_jax.objective import NMAX

__all__ = ["Connector", "Geom", "LinkInfo", "PathJoint", "Module", "Design", "NMAX"]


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
    effort: float = float("inf")  # torque limit [N m] (URDF <limit effort>; inf: not given)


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
    robot_name: str = ""  # the URDF's <robot name> (the file name is the module's name)
    warnings: tuple[str, ...] = ()  # what loading it reported (logged with the path at each load)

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

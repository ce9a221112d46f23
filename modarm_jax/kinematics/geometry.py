"""Geometry helpers shared by the kinematics and the compiler (numpy, host side)."""

from __future__ import annotations

import numpy as np

__all__ = ["covering_spheres", "mjcf_size", "homogeneous", "rpy_from_matrix"]


def covering_spheres(kind: str, size: tuple[float, ...]) -> list[tuple[np.ndarray, float]]:
    """Spheres whose union covers the geom (MJCF sizes: box half-extents, cylinder
    (radius, half-length), sphere (radius,)), in the geom frame. Conservative by design:
    a cylinder is cut into slices no longer than 1.5 x its radius, each covered by the sphere
    through its rims (radii grow by at most 25%, and a flat end is passed by at most half a
    radius), a box into near-cubic cells covered by their circumscribed spheres."""
    if kind == "sphere":
        return [(np.zeros(3), float(size[0]))]
    if kind == "cylinder":
        # n slices of length d <= 1.5 r, a sphere at each slice's centre through its rims
        r, h = float(size[0]), float(size[1])
        n = max(1, int(np.ceil(2 * h / (1.5 * r))))
        d = 2 * h / n
        R = float(np.hypot(r, d / 2))
        return [(np.array([0.0, 0.0, -h + (i + 0.5) * d]), R) for i in range(n)]
    if kind == "box":
        half = np.asarray(size[:3], dtype=np.float64)
        t = float(half.min())  # cells roughly cubes of the smallest extent
        counts = [max(1, min(8, int(np.ceil(hx / (1.5 * t))))) for hx in half]
        cell = half / np.asarray(counts)  # half-extent of each cell
        R = float(np.linalg.norm(cell))
        grids = [
            (-hx + cx * (2 * np.arange(c) + 1))
            for hx, cx, c in zip(half, cell, counts, strict=True)
        ]
        return [(np.array([x, y, z]), R) for x in grids[0] for y in grids[1] for z in grids[2]]
    raise ValueError(f"unsupported geom kind {kind!r}")


def mjcf_size(kind: str, size: tuple[float, ...]) -> tuple[float, ...]:
    """MJCF size of a library geom: box full extents -> half-extents, cylinder (radius, length)
    -> (radius, half-length), sphere (radius,) unchanged."""
    if kind == "box":
        return tuple(s / 2 for s in size)
    if kind == "cylinder":
        return (size[0], size[1] / 2)
    return size


def homogeneous(R: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
    """The 4x4 transform with rotation R [3,3] and translation p [3] [m] (None: zero)."""
    T = np.eye(4)
    T[:3, :3] = R
    if p is not None:
        T[:3, 3] = p
    return T


def rpy_from_matrix(R: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw [rad] of R = Rz(yaw) Ry(pitch) Rx(roll); roll is solved from the rest,
    so the angles reproduce R to rounding also at pitch = +/-90 deg."""
    pitch = float(np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0])))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))  # any yaw at pitch = +/-90 deg: roll absorbs it
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    Rzy = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array(
        [[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]]
    )
    Rx = Rzy.T @ R
    roll = float(np.arctan2(Rx[2, 1], Rx[1, 1]))
    return np.array([roll, pitch, yaw])

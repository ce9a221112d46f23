"""Collision geometry of imported Timor bodies: primitives stay primitives, meshes become boxes
(their bounding box when the mesh file can be read: STL, OBJ, VRML; else a box around the body's
connector, joint and COM points padded by MESH_PAD), each mesh noted in the report."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from modarm_jax.library.timor_parse import _Body, _inv, _Joint, _translation

__all__ = ["MESH_PAD"]

MESH_PAD = 0.03  # [m] padding of the fallback box of a mesh of unknown size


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


def _key_points(bid: str, bodies: dict[str, _Body], conns: list, adj: dict) -> list[np.ndarray]:
    """The body's connector and joint origins and its COM (when it has mass), body frame."""
    pts = [T[:3, 3] for (b, _, T, _) in conns if b == bid]
    for j in adj[bid]:
        pts.append(j.T_pj[:3, 3] if j.parent == bid else _inv(j.T_jc)[:3, 3])
    if bodies[bid].mass > 0:
        pts.append(bodies[bid].com)
    return pts


def _shapes(
    bodies: dict[str, _Body],
    conns: list,
    adj: dict[str, list[_Joint]],
    base_dir: Path,
    notes: list[str],
) -> dict[str, list[tuple[str, tuple, np.ndarray]]]:
    """Each body's collision shapes (kind, size, T_body_geom) with every mesh as a box."""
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
                pts = np.asarray(_key_points(bid, bodies, conns, adj) + [T[:3, 3]])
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
    return shapes

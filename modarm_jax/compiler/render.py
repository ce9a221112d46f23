"""Pictures of a design at its joint solutions, one PNG per target: MuJoCo offscreen rendering
(`mujoco.Renderer`) in a child process when a GL backend works (MUJOCO_GL = egl or osmesa), else a
matplotlib 3D drawing of the collision geometry; obstacles as boxes, the target as a red point
with its approach direction, the tool axis in green. Never raises for a missing GL.

Run as a script (`python render.py --worker SPEC.json`) it is the GL child process; that path
imports only the standard library, numpy and mujoco.
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct as _struct
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import numpy as np

__all__ = ["RenderInfo", "render_targets", "scene_mjcf", "gl_backends", "write_png"]

ARROW = 0.15  # [m] length of the direction arrows
CAMERA = {"lookat": [0.0, 0.0, 0.35], "distance": 2.3, "azimuth": 135.0, "elevation": -22.0}


@dataclasses.dataclass(frozen=True)
class RenderInfo:
    """paths written, backend used ("mujoco-egl", "mujoco-osmesa", "matplotlib" or "none"), and
    why a GL backend was not used (empty when it was)."""

    paths: tuple[Path, ...]
    backend: str
    note: str = ""


def write_png(path: str | Path, img: np.ndarray) -> None:
    """Write an RGB uint8 image [H,W,3] as PNG (no imaging library needed)."""
    img = np.ascontiguousarray(img[..., :3], dtype=np.uint8)
    h, w = img.shape[:2]
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return (
            _struct.pack(">I", len(data))
            + tag
            + data
            + _struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)
        )

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", _struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    Path(path).write_bytes(png)


# ------------------------------------------------------------------------------ scene


def _fmt(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def _tool_pose(xml: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from modarm_jax.compiler.mj import mujoco

    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[: len(q)] = q
    mujoco.mj_kinematics(m, d)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool")
    return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3)[:, 2].copy()


def scene_mjcf(design, q, target_pos, target_dir, obstacles=None) -> str:
    """Full MJCF of the design (`design_mjcf`) plus a floor, lights, the target (red
    sphere and approach arrow ending at it) and the tool axis at q (green), all visual only."""
    from modarm_jax.compiler.mjcf import design_mjcf

    xml = design_mjcf(design, obstacles=obstacles)
    p_tool, n_tool = _tool_pose(xml, np.asarray(q, dtype=np.float64))
    root = ET.fromstring(xml)
    vis = ET.SubElement(root, "visual")
    ET.SubElement(vis, "global", offwidth="1280", offheight="960")
    ET.SubElement(vis, "headlight", ambient="0.35 0.35 0.35", diffuse="0.5 0.5 0.5")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset, "texture", name="grid", type="2d", builtin="checker", width="256", height="256",
        rgb1="0.82 0.84 0.86", rgb2="0.72 0.74 0.77",
    )  # fmt: skip
    ET.SubElement(asset, "material", name="floor", texture="grid", texrepeat="8 8")
    ET.SubElement(
        asset, "texture", name="sky", type="skybox", builtin="gradient", width="128",
        height="128", rgb1="0.55 0.65 0.8", rgb2="0.95 0.96 1",
    )  # fmt: skip
    world = root.find("worldbody")
    assert world is not None
    ET.SubElement(world, "light", pos="0.5 -0.5 2.5", dir="-0.2 0.2 -1", directional="true")
    vis_only = {"contype": "0", "conaffinity": "0", "group": "1"}
    ET.SubElement(world, "geom", name="floor", type="plane", size="1 1 0.01", pos="0 0 -0.001",
                  material="floor", **vis_only)  # fmt: skip
    p = np.asarray(target_pos, dtype=np.float64)
    n = np.asarray(target_dir, dtype=np.float64)
    n = n / np.linalg.norm(n)
    ET.SubElement(world, "geom", name="target", type="sphere", size="0.02", pos=_fmt(p),
                  rgba="0.9 0.1 0.1 1", **vis_only)  # fmt: skip
    ET.SubElement(world, "geom", name="target_dir", type="capsule", size="0.006",
                  fromto=_fmt(np.concatenate([p - ARROW * n, p])), rgba="0.9 0.1 0.1 1",
                  **vis_only)  # fmt: skip
    ET.SubElement(world, "geom", name="tool_axis", type="capsule", size="0.005",
                  fromto=_fmt(np.concatenate([p_tool, p_tool + 0.8 * ARROW * n_tool])),
                  rgba="0.1 0.75 0.2 1", **vis_only)  # fmt: skip
    return ET.tostring(root, encoding="unicode")


# ------------------------------------------------------------------------------ GL child


def gl_backends() -> list[str]:
    """MUJOCO_GL values to try: the user's setting, else egl then osmesa (glfw with a display)."""
    env = os.environ.get("MUJOCO_GL", "").strip().lower()
    if env in ("disable", "disabled", "off", "false", "0"):
        return []
    if env:
        return [env]
    out = ["egl", "osmesa"]
    if os.environ.get("DISPLAY"):
        out.append("glfw")
    return out


def _worker(spec_path: str) -> int:
    from modarm_jax.compiler.mj import mujoco

    spec = json.loads(Path(spec_path).read_text())
    for item in spec["items"]:
        m = mujoco.MjModel.from_xml_string(item["xml"])
        d = mujoco.MjData(m)
        d.qpos[: len(item["qpos"])] = item["qpos"]
        mujoco.mj_forward(m, d)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = spec["camera"]["lookat"]
        cam.distance = spec["camera"]["distance"]
        cam.azimuth = spec["camera"]["azimuth"]
        cam.elevation = spec["camera"]["elevation"]
        r = mujoco.Renderer(m, spec["height"], spec["width"])
        try:
            r.update_scene(d, camera=cam)
            img = r.render()
        finally:
            r.close()
        write_png(item["path"], img)
    return 0


def _render_gl(items: list[dict], size: tuple[int, int], timeout: float) -> tuple[str, str]:
    """Render in a child process; returns (backend, note). backend "" when every try failed."""
    notes = []
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "spec.json"
        spec.write_text(
            json.dumps({"items": items, "width": size[0], "height": size[1], "camera": CAMERA})
        )
        for b in gl_backends():
            for it in items:
                Path(it["path"]).unlink(missing_ok=True)
            env = dict(os.environ, MUJOCO_GL=b)
            if b == "egl":
                env.setdefault("PYOPENGL_PLATFORM", "egl")
            elif b == "osmesa":
                env["PYOPENGL_PLATFORM"] = "osmesa"
            try:
                p = subprocess.run(
                    [sys.executable, "-P", str(Path(__file__).resolve()), "--worker", str(spec)],
                    env=env, capture_output=True, text=True, timeout=timeout,
                )  # fmt: skip
            except (subprocess.TimeoutExpired, OSError) as e:
                notes.append(f"{b}: {type(e).__name__}")
                continue
            if p.returncode == 0 and all(Path(it["path"]).is_file() for it in items):
                return f"mujoco-{b}", ""
            last = (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]
            notes.append(f"{b}: {last[:160]}")
    return "", "; ".join(notes) or "no GL backend to try (MUJOCO_GL disabled)"


# ------------------------------------------------------------------------------ matplotlib


def _box_faces(lo, hi) -> list[np.ndarray]:
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])  # fmt: skip
    idx = [[0, 1, 2, 3], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 3, 7, 4]]
    return [v[i] for i in idx]


def _draw_skeleton(ax, m, d) -> None:
    """The kinematic skeleton: a line from each body's parent to the body."""
    for b in range(1, m.nbody):
        a = d.xpos[m.body_parentid[b]]
        c = d.xpos[b]
        ax.plot(*np.stack([a, c]).T, color="0.35", lw=1.0)


def _draw_arm_geoms(ax, m, d) -> None:
    """The arm's collision geoms: cylinders and capsules as thick lines, boxes as faces, other
    kinds as points (scene extras, obstacles and the target are skipped)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from modarm_jax.compiler.mj import mujoco

    for g in range(m.ngeom):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name.startswith(("obstacle", "floor", "target", "tool_axis")):
            continue
        col = m.geom_rgba[g, :3]
        c, R, s = d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3), m.geom_size[g]
        gt = int(m.geom_type[g])
        if gt in (int(mujoco.mjtGeom.mjGEOM_CYLINDER), int(mujoco.mjtGeom.mjGEOM_CAPSULE)):
            ends = np.stack([c - s[1] * R[:, 2], c + s[1] * R[:, 2]])
            ax.plot(*ends.T, color=col, lw=max(1.5, 250 * s[0]), solid_capstyle="round")
        elif gt == int(mujoco.mjtGeom.mjGEOM_BOX):
            lo, hi = -s, s
            faces = [(R @ f.T).T + c for f in _box_faces(lo, hi)]
            ax.add_collection3d(
                Poly3DCollection(faces, facecolor=col, edgecolor="0.2", lw=0.3, alpha=0.9)
            )
        else:
            ax.scatter(*c, color=col, s=max(4, 4e4 * s[0] ** 2))


def _draw_obstacles(ax, obstacles) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    for lo, hi in np.asarray(obstacles).reshape(-1, 2, 3):
        ax.add_collection3d(
            Poly3DCollection(
                _box_faces(lo, hi),
                facecolor=(0.95, 0.55, 0.1, 0.3),
                edgecolor=(0.7, 0.35, 0.0, 0.8),
                lw=0.6,
            )
        )


def _draw_target_and_tool(ax, m, d, target_pos, target_dir) -> None:
    """The target (red point and approach arrow ending at it) and the tool axis (green)."""
    from modarm_jax.compiler.mj import mujoco

    p = np.asarray(target_pos, dtype=np.float64)
    n = np.asarray(target_dir, dtype=np.float64)
    n = n / np.linalg.norm(n)
    ax.scatter(*p, color="red", s=40, depthshade=False, label="target")
    ax.quiver(*(p - ARROW * n), *(ARROW * n), color="red", arrow_length_ratio=0.3, lw=1.5)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool")
    pt, nt = d.site_xpos[sid], d.site_xmat[sid].reshape(3, 3)[:, 2]
    ax.quiver(*pt, *(0.8 * ARROW * nt), color="green", arrow_length_ratio=0.3, lw=1.5)
    ax.scatter(*pt, color="green", s=15, depthshade=False, label="tool")


def _style_axes(ax, title: str) -> None:
    """Workspace limits [m] (x, y in -1..1, z in 0..1), labels, view and legend."""
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_zlim(0, 1)
    ax.set_box_aspect((2, 2, 1))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.view_init(elev=22, azim=-45)
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", fontsize=8)


def _render_matplotlib(
    xml: str, q, target_pos, target_dir, obstacles, path: Path, title: str
) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from modarm_jax.compiler.mj import mujoco

    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    d.qpos[: len(q)] = q
    mujoco.mj_kinematics(m, d)
    fig = Figure(figsize=(6.4, 4.8), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    _draw_skeleton(ax, m, d)
    _draw_arm_geoms(ax, m, d)
    _draw_obstacles(ax, obstacles)
    _draw_target_and_tool(ax, m, d, target_pos, target_dir)
    _style_axes(ax, title)
    fig.savefig(path)


# ------------------------------------------------------------------------------ driver


def render_targets(
    design,
    tasks,
    q,
    out_dir: str | Path,
    prefix: str = "target",
    backend: str = "auto",
    size: tuple[int, int] = (640, 480),
    timeout: float = 120.0,
) -> RenderInfo:
    """One picture `<prefix>_<t>.png` per task t of `design` (library Design) at q[t] [N_J]
    [rad] (chain order) with the task's obstacles and target. backend: "auto" (MuJoCo GL if a
    backend works, else matplotlib), "mujoco", "matplotlib". Failures give backend "none"."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    T = len(tasks)
    q = [np.asarray(q[t], dtype=np.float64) for t in range(T)]
    paths = [out / f"{prefix}_{t}.png" for t in range(T)]
    scenes, obstacles = [], []
    for t in range(T):
        obs = tasks.boxes(t)
        obstacles.append(obs)
        scenes.append(scene_mjcf(design, q[t], tasks.position[t], tasks.direction[t], obs))
    note = ""
    if backend in ("auto", "mujoco"):
        items = [
            {"xml": x, "qpos": q[t].tolist(), "path": str(paths[t])} for t, x in enumerate(scenes)
        ]
        used, note = _render_gl(items, size, timeout)
        if used:
            return RenderInfo(tuple(paths), used)
        if backend == "mujoco":
            return RenderInfo((), "none", note)
    try:
        from modarm_jax.compiler.mjcf import design_mjcf

        for t in range(T):
            xml = design_mjcf(design)
            title = f"target {t}: " + " - ".join(design.names)
            if len(title) > 90:
                title = title[:87] + "..."
            _render_matplotlib(
                xml, q[t], tasks.position[t], tasks.direction[t], obstacles[t], paths[t], title
            )
    except Exception as e:  # never fail a search because of a picture
        return RenderInfo((), "none", f"{note}; matplotlib: {type(e).__name__}: {e}".strip("; "))
    return RenderInfo(tuple(paths), "matplotlib", note)


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "--worker":
    sys.exit(_worker(sys.argv[2]))

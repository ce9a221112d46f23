"""Compiler: module URDFs -> MJCF (per module and per assembled design), URDF export, and the
padded chain arrays read from the compiled template model.

Two MJCF forms of a design:
- the *full* model (`design_mjcf`, `write_mjcf`): one body per URDF link, joints with their
  original axes, masses and inertias, collision geoms, a `tool` site; hinges in chain order;
- the *template* model (`template_mjcf`): one body per joint slot (S slots, padded), every
  hinge about its body's z-axis, passive modules folded into the slot offsets. Its fields
  (body_pos, body_quat, jnt_range, site_pos, site_quat, geoms) are what `compile_chain` reads
  into a `Chain`, and what `mjx_tool_pose` batches as MJX models.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from modarm_jax.errors import DesignError
from modarm_jax.kinematics import (
    NUM_SLOTS,
    NUM_SPHERES,
    Chain,
    axis_to_z_rotation,
    covering_spheres,
    homogeneous,
    rpy_from_matrix,
)
from modarm_jax.library import Design, Geom, LinkInfo, Module

__all__ = [
    "assemble",
    "PlacedDesign",
    "module_mjcf",
    "design_mjcf",
    "template_mjcf",
    "compile_chain",
    "chain_from_model",
    "write_mjcf",
    "write_urdf",
    "template_mjx_model",
    "mjx_tool_pose",
]

# ------------------------------------------------------------------------------ assembly


@dataclass
class PlacedLink:
    module_index: int
    module: Module
    link: LinkInfo
    frame: int  # global frame index (0 = world, k = after joint k)
    T_frame_link: np.ndarray


@dataclass
class PlacedJoint:
    name: str
    T_prev_joint: np.ndarray  # in global frame k-1 (frame after the previous joint)
    axis: np.ndarray
    lower: float
    upper: float
    child: PlacedLink | None  # the link whose frame is the joint's segment frame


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


def _link_body_name(i: int, module: Module, link: LinkInfo) -> str:
    return f"m{i:02d}_{module.name}__{link.name}"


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
                    child=None,
                )
            )
            g += 1
            seg_T[s], seg_g[s] = np.eye(4), g
        for lk in m.links:
            pl = PlacedLink(i, m, lk, seg_g[lk.segment], seg_T[lk.segment] @ lk.T_seg_link)
            links.append(pl)
        T_cur = seg_T[len(m.joints)] @ m.T_seg_out
    return PlacedDesign(joints=joints, links=links, T_last_tool=T_cur, mass=design.mass)


# --------------------------------------------------------------------------- XML helpers


def _fmt(v) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.ravel(v))


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _pose_attrs(el: ET.Element, T: np.ndarray) -> None:
    el.set("pos", _fmt(T[:3, 3]))
    el.set("quat", _fmt(_quat(T[:3, :3])))


def _geom_el(parent: ET.Element, geom: Geom, T: np.ndarray, name: str, rgba: str) -> None:
    """Add a collision geom; MJCF sizes are half-extents (box) and half-length (cylinder)."""
    el = ET.SubElement(parent, "geom", name=name, type=geom.kind, rgba=rgba)
    if geom.kind == "box":
        el.set("size", _fmt(np.asarray(geom.size) / 2))
    elif geom.kind == "cylinder":
        el.set("size", _fmt([geom.size[0], geom.size[1] / 2]))
    else:
        el.set("size", _fmt(geom.size))
    _pose_attrs(el, T)


def _inertial_el(parent: ET.Element, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
    I = 0.5 * (inertia + inertia.T)
    el = ET.SubElement(parent, "inertial", pos=_fmt(com), mass=f"{mass:.17g}")
    el.set("fullinertia", _fmt([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))


def _mujoco_root(name: str) -> tuple[ET.Element, ET.Element]:
    root = ET.Element("mujoco", model=name)
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", gravity="0 0 -9.81")
    world = ET.SubElement(root, "worldbody")
    return root, world


def _to_string(root: ET.Element) -> str:
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


_RGBA = ["0.55 0.6 0.7 1", "0.85 0.45 0.2 1", "0.3 0.3 0.35 1"]


def _rgba(module: Module) -> str:
    return _RGBA[{"passive": 0, "active": 1, "base": 2}[module.kind]]


def _add_link_body(parent: ET.Element, pl: PlacedLink, T: np.ndarray) -> ET.Element:
    body = ET.SubElement(parent, "body", name=_link_body_name(pl.module_index, pl.module, pl.link))
    _pose_attrs(body, T)
    lk = pl.link
    if lk.mass > 0:
        _inertial_el(body, lk.mass, lk.com, lk.inertia)
    for k, g in enumerate(lk.geoms):
        _geom_el(body, g, g_T(pl, g), f"{body.get('name')}__g{k}", _rgba(pl.module))
    return body


def g_T(pl: PlacedLink, g: Geom) -> np.ndarray:
    """Geom pose in the link body's frame (Geom poses are stored in the segment frame)."""
    T_seg_link = pl.link.T_seg_link
    return np.linalg.inv(T_seg_link) @ g.T_seg_geom


def design_mjcf(
    design: Design, obstacles: np.ndarray | None = None, model_name: str = "arm"
) -> str:
    """Full MJCF of an assembled design: link bodies, hinges with original axes, `tool` site.

    obstacles: optional [K, 2, 3] array of axis-aligned boxes (lo, hi) [m] added as static geoms.
    """
    asm = assemble(design)
    root, world = _mujoco_root(model_name)
    # one body per global frame holds the hinge; links of that segment are its children.
    frame_body = {0: world}
    parent = world
    for k, pj in enumerate(asm.joints, start=1):
        jb = ET.SubElement(parent, "body", name=f"frame{k:02d}")
        _pose_attrs(jb, pj.T_prev_joint)
        ET.SubElement(
            jb,
            "joint",
            name=pj.name,
            type="hinge",
            axis=_fmt(pj.axis),
            range=f"{pj.lower:.17g} {pj.upper:.17g}",
            limited="true",
        )
        frame_body[k] = jb
        parent = jb
    for pl in asm.links:
        _add_link_body(frame_body[pl.frame], pl, pl.T_frame_link)
    site = ET.SubElement(
        frame_body[asm.num_joints], "site", name="tool", size="0.01", rgba="0 1 0 1"
    )
    _pose_attrs(site, asm.T_last_tool)
    _add_obstacles(world, obstacles)
    return _to_string(root)


def _add_obstacles(world: ET.Element, obstacles: np.ndarray | None) -> None:
    if obstacles is None:
        return
    for i, (lo, hi) in enumerate(np.asarray(obstacles, dtype=np.float64)):
        ET.SubElement(
            world,
            "geom",
            name=f"obstacle{i:03d}",
            type="box",
            pos=_fmt((lo + hi) / 2),
            size=_fmt((hi - lo) / 2),
            rgba="0.9 0.5 0.1 0.6",
        )


def module_mjcf(module: Module) -> str:
    """MJCF of a single module at the origin (input frame = world), joints at 0 free to move."""
    single = Design(names=(module.name,), modules=(module,))
    return design_mjcf(single, model_name=module.name)


# ---------------------------------------------------------------- template (slot) model


def _alignments(asm: PlacedDesign) -> list[np.ndarray]:
    """align[k]: rotation from the original frame k to the normalised frame k (z = joint axis)."""
    return [np.eye(3)] + [axis_to_z_rotation(j.axis) for j in asm.joints]


def template_mjcf(
    design: Design, num_slots: int = NUM_SLOTS, obstacles: np.ndarray | None = None
) -> str:
    """Compact slot model: S nested bodies `slotK` with hinges about z, padded to `num_slots`."""
    asm = assemble(design)
    n = asm.num_joints
    if n > num_slots:
        raise DesignError(
            f"design {list(design.names)} has {n} actuated joints, more than num_slots={num_slots}"
        )
    align = _alignments(asm)
    root, world = _mujoco_root("template")
    root.find("compiler").set("boundmass", "1e-9")  # type: ignore[union-attr]
    root.find("compiler").set("boundinertia", "1e-12")  # type: ignore[union-attr]
    bodies = [world]
    for k in range(1, num_slots + 1):
        b = ET.SubElement(bodies[-1], "body", name=f"slot{k:02d}")
        if k <= n:
            pj = asm.joints[k - 1]
            X = homogeneous(align[k - 1].T) @ pj.T_prev_joint @ homogeneous(align[k])
            _pose_attrs(b, X)
            ET.SubElement(
                b, "joint", name=f"q{k:02d}", type="hinge", axis="0 0 1",
                range=f"{pj.lower:.17g} {pj.upper:.17g}", limited="true",
            )  # fmt: skip
        else:
            ET.SubElement(b, "joint", name=f"q{k:02d}", type="hinge", axis="0 0 1", limited="false")
        bodies.append(b)
    # lump links per slot into one inertial and put their geoms in the slot body
    for k in range(0, n + 1):
        placed = [pl for pl in asm.links if pl.frame == k]
        Tn = [homogeneous(align[k].T) @ pl.T_frame_link for pl in placed]
        mass = sum(pl.link.mass for pl in placed)
        if mass > 0 and k > 0:
            com = (
                sum(
                    pl.link.mass * (T[:3, :3] @ pl.link.com + T[:3, 3])
                    for pl, T in zip(placed, Tn, strict=True)
                )
                / mass
            )
            I = np.zeros((3, 3))
            for pl, T in zip(placed, Tn, strict=True):
                R = T[:3, :3]
                c = R @ pl.link.com + T[:3, 3] - com
                I += R @ pl.link.inertia @ R.T + pl.link.mass * (c @ c * np.eye(3) - np.outer(c, c))
            # insert inertial first (MJCF allows any order, keep it tidy)
            el = ET.Element("inertial", pos=_fmt(com), mass=f"{mass:.17g}")
            I = 0.5 * (I + I.T)
            el.set("fullinertia", _fmt([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))
            bodies[k].insert(0, el)
        for pl, T in zip(placed, Tn, strict=True):
            for gi, g in enumerate(pl.link.geoms):
                name = f"{_link_body_name(pl.module_index, pl.module, pl.link)}__g{gi}"
                _geom_el(
                    bodies[k],
                    g,
                    T @ g_T(pl, g),
                    name,
                    _rgba(pl.module),
                )
    site = ET.SubElement(bodies[n], "site", name="tool", size="0.01")
    _pose_attrs(site, homogeneous(align[n].T) @ asm.T_last_tool)
    _add_obstacles(world, obstacles)
    return _to_string(root)


_GEOM_KIND = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
}


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=np.float64))
    return R.reshape(3, 3)


def chain_from_model(model: mujoco.MjModel, mass: float, num_spheres: int = NUM_SPHERES) -> Chain:
    """Read a template model's fields into a (numpy, float64) Chain."""
    S = model.njnt
    body = np.arange(1, S + 1)
    rot = np.stack([_quat_to_mat(model.body_quat[b]) for b in body])
    limited = model.jnt_limited.astype(bool)
    lower = np.where(limited, model.jnt_range[:, 0], 0.0)
    upper = np.where(limited, model.jnt_range[:, 1], 0.0)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")
    spheres = []
    for gid in range(model.ngeom):
        if model.geom_bodyid[gid] == 0 and mujoco.mj_id2name(
            model, mujoco.mjtObj.mjOBJ_GEOM, gid
        ).startswith("obstacle"):
            continue
        kind = _GEOM_KIND.get(int(model.geom_type[gid]))
        if kind is None:
            continue
        Rg = _quat_to_mat(model.geom_quat[gid])
        for c, r in covering_spheres(kind, tuple(model.geom_size[gid])):
            spheres.append((int(model.geom_bodyid[gid]), Rg @ c + model.geom_pos[gid], r))
    if len(spheres) > num_spheres:
        raise DesignError(
            f"design needs {len(spheres)} collision spheres, more than num_spheres={num_spheres}"
        )
    sphere_pos = np.zeros((num_spheres, 3))
    sphere_radius = np.zeros(num_spheres)
    sphere_slot = np.zeros(num_spheres, dtype=np.int32)
    for i, (b, c, r) in enumerate(spheres):
        sphere_pos[i], sphere_radius[i], sphere_slot[i] = c, r, b
    return Chain(
        rot=rot,
        pos=model.body_pos[body].copy(),
        lower=lower,
        upper=upper,
        active=limited,
        tool_rot=_quat_to_mat(model.site_quat[sid]),
        tool_pos=model.site_pos[sid].copy(),
        sphere_pos=sphere_pos,
        sphere_radius=sphere_radius,
        sphere_slot=sphere_slot,
        mass=np.float64(mass),
        num_joints=np.int32(limited.sum()),
    )


def compile_chain(
    design: Design, num_slots: int = NUM_SLOTS, num_spheres: int = NUM_SPHERES
) -> Chain:
    """Design -> template MJCF -> mujoco.MjModel -> padded Chain (numpy float64)."""
    model = mujoco.MjModel.from_xml_string(template_mjcf(design, num_slots))
    return chain_from_model(model, design.mass, num_spheres)


# ------------------------------------------------------------------------------- MJX path


def _mjx():
    """Import mujoco.mjx without its stdout chatter about the optional warp backend."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


def template_mjx_model(num_slots: int = NUM_SLOTS):
    """An MJX model of the bare slot template (S hinges about z and a `tool` site)."""
    mjx = _mjx()

    root, world = _mujoco_root("template")
    root.find("compiler").set("boundmass", "1e-9")  # type: ignore[union-attr]
    root.find("compiler").set("boundinertia", "1e-12")  # type: ignore[union-attr]
    parent = world
    for k in range(1, num_slots + 1):
        parent = ET.SubElement(parent, "body", name=f"slot{k:02d}")
        ET.SubElement(
            parent, "joint", name=f"q{k:02d}", type="hinge", axis="0 0 1", limited="false"
        )
    ET.SubElement(parent, "site", name="tool", size="0.01")
    model = mujoco.MjModel.from_xml_string(_to_string(root))
    return mjx.put_model(model)


def _mat_to_quat_jnp(R: jax.Array) -> jax.Array:
    """Rotation matrix -> unit quaternion (w, x, y, z), robust branch-free form."""
    m00, m11, m22 = R[0, 0], R[1, 1], R[2, 2]
    w = jnp.sqrt(jnp.maximum(0.0, 1 + m00 + m11 + m22)) / 2
    x = jnp.sqrt(jnp.maximum(0.0, 1 + m00 - m11 - m22)) / 2
    y = jnp.sqrt(jnp.maximum(0.0, 1 - m00 + m11 - m22)) / 2
    z = jnp.sqrt(jnp.maximum(0.0, 1 - m00 - m11 + m22)) / 2
    x = jnp.copysign(x, R[2, 1] - R[1, 2])
    y = jnp.copysign(y, R[0, 2] - R[2, 0])
    z = jnp.copysign(z, R[1, 0] - R[0, 1])
    q = jnp.stack([w, x, y, z])
    return q / jnp.linalg.norm(q)


def mjx_tool_pose(mx, chain: Chain, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Tool pose by `mjx.kinematics` on the template model with this chain's fields
    (single item; vmap over chain and q for a batch of designs = a batch of MJX models)."""
    mjx = _mjx()

    S = chain.lower.shape[-1]
    body_pos = mx.body_pos.at[1 : S + 1].set(chain.pos)
    body_quat = mx.body_quat.at[1 : S + 1].set(jax.vmap(_mat_to_quat_jnp)(chain.rot))
    m = mx.replace(
        body_pos=body_pos,
        body_quat=body_quat,
        site_pos=mx.site_pos.at[0].set(chain.tool_pos),
        site_quat=mx.site_quat.at[0].set(_mat_to_quat_jnp(chain.tool_rot)),
        jnt_range=jnp.stack([chain.lower, chain.upper], axis=-1),
    )
    d = mjx.make_data(m).replace(qpos=q * chain.active)
    d = mjx.kinematics(m, d)
    return d.site_xpos[0], d.site_xmat[0].reshape(3, 3)


# ---------------------------------------------------------------------------------- export


def write_mjcf(design: Design, path: str | Path, obstacles: np.ndarray | None = None) -> Path:
    """Write the full MJCF of a design (site `tool`, hinges in chain order = order of q)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(design_mjcf(design, obstacles=obstacles))
    return path


def urdf_string(design: Design, robot_name: str = "arm") -> str:
    """One URDF of the assembled arm; ends in a link `tool`; revolute joints in chain order."""
    asm = assemble(design)
    robot = ET.Element("robot", name=robot_name)
    ET.SubElement(robot, "link", name="world")
    frame_link = {0: "world"}
    for k, pj in enumerate(asm.joints, start=1):
        ln = f"frame{k:02d}"
        ET.SubElement(robot, "link", name=ln)
        j = ET.SubElement(robot, "joint", name=pj.name, type="revolute")
        ET.SubElement(j, "parent", link=frame_link[k - 1])
        ET.SubElement(j, "child", link=ln)
        _urdf_origin(j, pj.T_prev_joint)
        ET.SubElement(j, "axis", xyz=_fmt(pj.axis))
        ET.SubElement(
            j,
            "limit",
            lower=f"{pj.lower:.17g}",
            upper=f"{pj.upper:.17g}",
            effort="100",
            velocity="2",
        )
        frame_link[k] = ln
    for pl in asm.links:
        name = _link_body_name(pl.module_index, pl.module, pl.link)
        link = ET.SubElement(robot, "link", name=name)
        lk = pl.link
        if lk.mass > 0:
            inert = ET.SubElement(link, "inertial")
            ET.SubElement(inert, "origin", xyz=_fmt(lk.com), rpy="0 0 0")
            ET.SubElement(inert, "mass", value=f"{lk.mass:.17g}")
            I = lk.inertia
            ET.SubElement(
                inert, "inertia", ixx=f"{I[0, 0]:.17g}", iyy=f"{I[1, 1]:.17g}", izz=f"{I[2, 2]:.17g}",
                ixy=f"{I[0, 1]:.17g}", ixz=f"{I[0, 2]:.17g}", iyz=f"{I[1, 2]:.17g}",
            )  # fmt: skip
        for g in lk.geoms:
            T = g_T(pl, g)
            for tag in ("visual", "collision"):
                el = ET.SubElement(link, tag)
                _urdf_origin(el, T)
                geo = ET.SubElement(el, "geometry")
                if g.kind == "box":
                    ET.SubElement(geo, "box", size=_fmt(g.size))
                elif g.kind == "cylinder":
                    ET.SubElement(
                        geo, "cylinder", radius=f"{g.size[0]:.17g}", length=f"{g.size[1]:.17g}"
                    )
                else:
                    ET.SubElement(geo, "sphere", radius=f"{g.size[0]:.17g}")
        j = ET.SubElement(robot, "joint", name=f"{name}__fixed", type="fixed")
        ET.SubElement(j, "parent", link=frame_link[pl.frame])
        ET.SubElement(j, "child", link=name)
        _urdf_origin(j, pl.T_frame_link)
    ET.SubElement(robot, "link", name="tool")
    j = ET.SubElement(robot, "joint", name="tool_fixed", type="fixed")
    ET.SubElement(j, "parent", link=frame_link[asm.num_joints])
    ET.SubElement(j, "child", link="tool")
    _urdf_origin(j, asm.T_last_tool)
    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def _urdf_origin(parent: ET.Element, T: np.ndarray) -> None:
    ET.SubElement(parent, "origin", xyz=_fmt(T[:3, 3]), rpy=_fmt(rpy_from_matrix(T[:3, :3])))


def write_urdf(design: Design, path: str | Path) -> Path:
    """Write the assembled arm as one URDF (loads back with yourdfpy)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(urdf_string(design))
    return path

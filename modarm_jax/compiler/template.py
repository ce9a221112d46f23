"""The template (slot) model of a design and the padded chain read from it.

`template_mjcf` writes one body `slotKK` per joint slot (S slots, padded), every hinge about its
body's z-axis, passive modules folded into the slot offsets and each slot's links lumped into
one inertial. Its fields (body_pos, body_quat, jnt_range, site_pos, site_quat, geoms) are what
`chain_from_model` reads into a `Chain` (`compile_chain` = both steps), and what
`mjx_tool_pose` sets on the bare MJX template (`template_mjx_model`) for a batch of designs.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax.compiler.elements import (
    add_obstacles,
    geom_element,
    inertial_element,
    module_rgba,
    mujoco_root,
    pose_attrs,
    to_string,
    torque_limit_attrs,
)
from modarm_jax.compiler.mj import mujoco
from modarm_jax.compiler.placement import (
    PlacedDesign,
    PlacedLink,
    assemble,
    geom_in_link,
    link_body_name,
)
from modarm_jax.errors import DesignError
from modarm_jax.kinematics import (
    NUM_SLOTS,
    NUM_SPHERES,
    Chain,
    axis_to_z_rotation,
    covering_spheres,
    homogeneous,
)
from modarm_jax.library import Design

__all__ = [
    "template_mjcf",
    "compile_chain",
    "chain_from_model",
    "template_mjx_model",
    "mjx_tool_pose",
]

# ---------------------------------------------------------------- template (slot) model


def _alignments(asm: PlacedDesign) -> list[np.ndarray]:
    """align[k]: rotation from the original frame k to the normalised frame k (z = joint axis)."""
    return [np.eye(3)] + [axis_to_z_rotation(j.axis) for j in asm.joints]


def _template_root() -> tuple[ET.Element, ET.Element]:
    """Model root `template` with tiny mass/inertia bounds (empty slots stay massless)."""
    root, world = mujoco_root("template")
    root.find("compiler").set("boundmass", "1e-9")  # type: ignore[union-attr]
    root.find("compiler").set("boundinertia", "1e-12")  # type: ignore[union-attr]
    return root, world


def _add_slot_bodies(
    world: ET.Element, asm: PlacedDesign, align: list[np.ndarray], num_slots: int
) -> list[ET.Element]:
    """Nested bodies slot01..slotS with hinges `qKK` about z; [world, slot01, ..., slotS]."""
    n = asm.num_joints
    bodies = [world]
    for k in range(1, num_slots + 1):
        b = ET.SubElement(bodies[-1], "body", name=f"slot{k:02d}")
        if k <= n:
            pj = asm.joints[k - 1]
            X = homogeneous(align[k - 1].T) @ pj.T_prev_joint @ homogeneous(align[k])
            pose_attrs(b, X)
            ET.SubElement(
                b, "joint", name=f"q{k:02d}", type="hinge", axis="0 0 1",
                range=f"{pj.lower:.17g} {pj.upper:.17g}", limited="true",
                **torque_limit_attrs(pj.effort),
            )  # fmt: skip
        else:
            ET.SubElement(b, "joint", name=f"q{k:02d}", type="hinge", axis="0 0 1", limited="false")
        bodies.append(b)
    return bodies


def _lumped_inertial(placed: list[PlacedLink], Tn: list[np.ndarray], mass: float) -> ET.Element:
    """One inertial for the links of a slot (poses Tn in the slot frame), total mass `mass`."""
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
    return inertial_element(mass, com, I)


def _add_slot_links(body: ET.Element, k: int, asm: PlacedDesign, align: list[np.ndarray]) -> None:
    """Lump the links of frame k into one inertial and put their geoms in the slot body."""
    placed = [pl for pl in asm.links if pl.frame == k]
    Tn = [homogeneous(align[k].T) @ pl.T_frame_link for pl in placed]
    mass = sum(pl.link.mass for pl in placed)
    if mass > 0 and k > 0:
        # insert inertial first (MJCF allows any order, keep it tidy)
        body.insert(0, _lumped_inertial(placed, Tn, mass))
    for pl, T in zip(placed, Tn, strict=True):
        for gi, g in enumerate(pl.link.geoms):
            name = f"{link_body_name(pl)}__g{gi}"
            geom_element(body, g, T @ geom_in_link(pl, g), name, module_rgba(pl.module))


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
    root, world = _template_root()
    bodies = _add_slot_bodies(world, asm, align, num_slots)
    for k in range(0, n + 1):
        _add_slot_links(bodies[k], k, asm, align)
    site = ET.SubElement(bodies[n], "site", name="tool", size="0.01")
    pose_attrs(site, homogeneous(align[n].T) @ asm.T_last_tool)
    add_obstacles(world, obstacles)
    return to_string(root)


# ------------------------------------------------------------------ chain from the model

_GEOM_KIND = {
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
}


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=np.float64))
    return R.reshape(3, 3)


def _arm_geoms(model: mujoco.MjModel):
    """(geom id, kind, body, module) of the arm's sphere, cylinder and box geoms (obstacles
    skipped); module: the design position II of the geom's name `mII_...`."""
    for gid in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, gid)
        if model.geom_bodyid[gid] == 0 and name.startswith("obstacle"):
            continue
        kind = _GEOM_KIND.get(int(model.geom_type[gid]))
        if kind is not None:
            yield gid, kind, int(model.geom_bodyid[gid]), int(name[1:3])


def _model_spheres(model: mujoco.MjModel, num_spheres: int) -> tuple[np.ndarray, ...]:
    """Covering spheres of the arm's geoms, padded to `num_spheres`: (centre [P,3] in the body
    frame, radius [P], body = slot index [P], module [P])."""
    spheres = []
    for gid, kind, body, module in _arm_geoms(model):
        Rg = _quat_to_mat(model.geom_quat[gid])
        for c, r in covering_spheres(kind, tuple(model.geom_size[gid])):
            spheres.append((body, Rg @ c + model.geom_pos[gid], r, module))
    if len(spheres) > num_spheres:
        raise DesignError(
            f"design needs {len(spheres)} collision spheres, more than num_spheres={num_spheres}"
        )
    sphere_pos = np.zeros((num_spheres, 3))
    sphere_radius = np.zeros(num_spheres)
    sphere_slot = np.zeros(num_spheres, dtype=np.int32)
    sphere_module = np.zeros(num_spheres, dtype=np.int32)
    for i, (b, c, r, m) in enumerate(spheres):
        sphere_pos[i], sphere_radius[i], sphere_slot[i], sphere_module[i] = c, r, b, m
    return sphere_pos, sphere_radius, sphere_slot, sphere_module


def chain_from_model(model: mujoco.MjModel, mass: float, num_spheres: int = NUM_SPHERES) -> Chain:
    """Read a template model's fields into a (numpy, float64) Chain."""
    S = model.njnt
    body = np.arange(1, S + 1)
    rot = np.stack([_quat_to_mat(model.body_quat[b]) for b in body])
    limited = model.jnt_limited.astype(bool)
    lower = np.where(limited, model.jnt_range[:, 0], 0.0)
    upper = np.where(limited, model.jnt_range[:, 1], 0.0)
    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")
    sphere_pos, sphere_radius, sphere_slot, sphere_module = _model_spheres(model, num_spheres)
    lim = model.jnt_actfrclimited.astype(bool) & limited
    slot_mass = model.body_mass[: S + 1].copy()  # world (0) then slot01..slotS
    slot_mass[0] = 0.0  # the base's links stand on the world: they load no joint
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
        effort=np.where(lim, np.abs(model.jnt_actfrcrange[:, 1]), np.inf),
        slot_mass=slot_mass,
        slot_moment=slot_mass[:, None] * model.body_ipos[: S + 1],
        sphere_module=sphere_module,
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

    root, world = _template_root()
    parent = world
    for k in range(1, num_slots + 1):
        parent = ET.SubElement(parent, "body", name=f"slot{k:02d}")
        ET.SubElement(
            parent, "joint", name=f"q{k:02d}", type="hinge", axis="0 0 1", limited="false"
        )
    ET.SubElement(parent, "site", name="tool", size="0.01")
    model = mujoco.MjModel.from_xml_string(to_string(root))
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

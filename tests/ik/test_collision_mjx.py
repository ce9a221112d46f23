"""The IK's collision checks against MuJoCo C contacts (covering spheres) and against each
other (occupancy grid vs its occupied cells as boxes)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from modarm_jax.compiler import compile_chain, template_mjcf
from modarm_jax.ik import Boxes, Grid, collides, grid_collides
from modarm_jax.kinematics import sphere_centres
from modarm_jax.reach import grid_boxes

ARM = ["base_flange", "shoulder", "bend_90", "elbow", "link_350", "bend_90", "elbow", "wrist",
       "gripper"]  # fmt: skip


@pytest.fixture(scope="module")
def design(library):
    return library.design(ARM)


def _mujoco_hits(model, data, q):
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    for c in data.contact[: data.ncon]:
        names = (model.geom(c.geom1).name, model.geom(c.geom2).name)
        if any(n.startswith("obstacle") for n in names) and c.dist < 0:
            return True
    return False


def test_spheres_cover_mujoco_collisions(design):
    """Covering spheres are conservative: MuJoCo C contact => sphere hit (never the reverse
    miss), and the two agree on most random configurations."""
    d = design
    boxes = np.array(
        [[[0.15, -0.2, 0.2], [0.4, 0.05, 0.45]], [[-0.3, 0.1, 0.3], [-0.05, 0.35, 0.55]]]
    )
    m = mujoco.MjModel.from_xml_string(template_mjcf(d, obstacles=boxes))
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_FILTERPARENT)
    data = mujoco.MjData(m)
    ch = jax.tree.map(jnp.asarray, compile_chain(d))
    bx = Boxes(lo=jnp.asarray(boxes[:, 0], jnp.float32), hi=jnp.asarray(boxes[:, 1], jnp.float32),
               mask=jnp.ones(2, bool))  # fmt: skip
    rng = np.random.default_rng(2)
    qs = np.zeros((300, 15))
    qs[:, : d.num_joints] = rng.uniform(-2.5, 2.5, (300, d.num_joints))

    def box_free(chain, q, boxes):  # obstacle boxes only (MuJoCo has no floor here)
        return ~collides(sphere_centres(chain, q), chain.sphere_radius, boxes)

    free = np.asarray(jax.jit(jax.vmap(box_free, in_axes=(None, 0, None)))(
        jax.tree.map(lambda x: x.astype(jnp.float32) if x.dtype.kind == "f" else x, ch),
        jnp.asarray(qs, jnp.float32), bx))  # fmt: skip
    mj = np.array([_mujoco_hits(m, data, q) for q in qs])
    assert mj.sum() >= 20 and (~mj).sum() >= 20  # both outcomes occur
    assert not np.any(mj & free), "a MuJoCo contact was missed by the covering spheres"
    assert np.mean(mj == ~free) > 0.85


def test_grid_check_equals_box_check_over_occupied_cells():
    """The grid check (occupied cells packed and tested a chunk at a time) is exact for any
    radius: it agrees with testing every occupied cell as a box, also vmapped over grids with
    different numbers of occupied cells (0, fewer than a chunk, many chunks)."""
    rng = np.random.default_rng(3)
    G = 6
    density = np.array([0.0, 0.005, 0.02, 0.2, 0.5, 1.0])
    occ = jnp.asarray(rng.random((G, 8, 8, 4)) < density[:, None, None, None])
    boxes = jax.jit(jax.vmap(grid_boxes))(occ)  # jitted whole: one program per check
    centres = jnp.asarray(
        rng.uniform([-1.2, -1.2, -0.2], [1.2, 1.2, 1.2], (G, 700, 1, 3)), jnp.float32
    )
    radius = jnp.asarray(rng.uniform(0.0, 0.4, (G, 700, 1)), jnp.float32)
    by_grid = jax.jit(
        jax.vmap(jax.vmap(lambda c, r, o: grid_collides(c, r, Grid(o)), (0, 0, None)))
    )(centres, radius, occ)
    by_box = jax.jit(jax.vmap(jax.vmap(collides, (0, 0, None))))(centres, radius, boxes)
    assert 0.1 < float(np.mean(by_box[3])) < 0.9  # both outcomes are common
    assert not np.any(by_box[0])
    np.testing.assert_array_equal(by_grid, by_box)

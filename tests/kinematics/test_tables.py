"""Module tables and the jittable assembly from module indices: it equals the compiler's
template chain (the two routes from a design to its chain agree)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_designs

from modarm_jax.compiler import compile_chain
from modarm_jax.kinematics import (
    assemble_chain,
    design_indices,
    fk,
    module_tables,
    sphere_centres,
)


def _f32(ch):
    return jax.tree.map(
        lambda x: (
            jnp.asarray(x, jnp.float32) if np.asarray(x).dtype.kind == "f" else jnp.asarray(x)
        ),
        ch,
    )


@pytest.mark.parametrize("which", ["library", "tiny_library"])
def test_assemble_chain_equals_compile_chain(which, request):
    lib = request.getfixturevalue(which)
    tables = module_tables(lib)
    rng = np.random.default_rng(0)
    designs = random_designs(lib, rng, 5, max_len=12)
    idx = jnp.asarray(np.stack([design_indices(lib, d.names) for d in designs]))
    chains = jax.jit(jax.vmap(assemble_chain, in_axes=(None, 0)))(tables, idx)
    fk_jit = jax.jit(fk)
    spheres = jax.jit(sphere_centres)
    for b, d in enumerate(designs):
        ch_a = jax.tree.map(lambda x: x[b], chains)  # noqa: B023
        ch_c = _f32(compile_chain(d))
        assert int(ch_a.num_joints) == d.num_joints
        assert float(ch_a.mass) == pytest.approx(d.mass, rel=1e-6)
        q = rng.uniform(-1.5, 1.5, d.num_joints)
        q_a = np.zeros(ch_a.num_slots)
        q_a[np.asarray(ch_a.active)] = q
        q_c = np.zeros(15)
        q_c[: d.num_joints] = q
        pa, Ra = fk_jit(ch_a, jnp.asarray(q_a, jnp.float32))
        pc, Rc = fk_jit(ch_c, jnp.asarray(q_c, jnp.float32))
        np.testing.assert_allclose(pa, pc, atol=2e-6)
        np.testing.assert_allclose(Ra, Rc, atol=2e-6)
        sa = np.asarray(spheres(ch_a, jnp.asarray(q_a, jnp.float32)))[
            np.asarray(ch_a.sphere_radius) > 0
        ]
        sc = np.asarray(spheres(ch_c, jnp.asarray(q_c, jnp.float32)))[
            np.asarray(ch_c.sphere_radius) > 0
        ]
        assert sa.shape == sc.shape
        np.testing.assert_allclose(np.sort(sa, axis=0), np.sort(sc, axis=0), atol=2e-6)


def test_padding_slots_are_identities(library):
    tables = module_tables(library)
    idx = jnp.asarray(design_indices(library, ["base_flange", "shoulder", "gripper"]))
    ch = jax.jit(assemble_chain)(tables, idx)  # one program, not one per primitive
    assert int(ch.num_joints) == 1 and ch.num_slots == 15
    # slot 3 (first empty module) carries the gripper's in->tool offset, the rest are identities
    np.testing.assert_allclose(ch.pos[3], library["gripper"].T_seg_out[:3, 3], atol=1e-7)
    np.testing.assert_allclose(ch.rot[4:], np.tile(np.eye(3), (11, 1, 1)), atol=1e-7)
    np.testing.assert_allclose(ch.pos[4:], 0)
    assert not np.asarray(ch.active)[3:].any()
    np.testing.assert_allclose(ch.tool_rot, np.eye(3))


@pytest.fixture(scope="module")
def two_joint_tiny(tiny_library, tmp_path_factory):
    """The tiny library declared with two joint slots per module (30 module slots)."""
    import json
    import shutil

    from modarm_jax.library import load_library

    folder = tmp_path_factory.mktemp("tiny2")
    for f in tiny_library.path.glob("*.urdf"):
        shutil.copy(f, folder)
    (folder / "library.json").write_text(json.dumps({"max_joints_per_module": 2}))
    return load_library(folder)


def _np_pose_and_spheres(chain, q):
    """float64 numpy forward kinematics of one chain (the Chain docstring's frames): the tool
    pose (position, rotation) and the world centres of the spheres."""
    R, p = [np.eye(3)], [np.zeros(3)]
    for k in range(chain.num_slots):
        c, s_ = np.cos(q[k]), np.sin(q[k])
        Rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        p.append(p[-1] + R[-1] @ np.asarray(chain.pos[k], np.float64))
        R.append(R[-1] @ np.asarray(chain.rot[k], np.float64) @ Rz)
    tool_p = p[-1] + R[-1] @ np.asarray(chain.tool_pos, np.float64)
    tool_R = R[-1] @ np.asarray(chain.tool_rot, np.float64)
    slot = np.asarray(chain.sphere_slot)
    sph = np.asarray(chain.sphere_pos, np.float64)
    centres = np.stack([p[f] + R[f] @ x for f, x in zip(slot, sph, strict=True)])
    return tool_p, tool_R, centres[np.asarray(chain.sphere_radius) > 0]


@pytest.mark.parametrize("which", ["library", "two_joint_tiny"])
def test_compact_chain_is_the_same_arm_on_fewer_slots(which, request):
    from modarm_jax.kinematics import compact_chain

    lib = request.getfixturevalue(which)
    tables = module_tables(lib)
    rng = np.random.default_rng(1)
    designs = [d for d in random_designs(lib, rng, 12, max_len=9) if d.num_joints <= 8][:4]
    idx = jnp.asarray(np.stack([design_indices(lib, d.names) for d in designs]))

    @jax.jit
    def chains(tables, idx):
        full = jax.vmap(assemble_chain, in_axes=(None, 0))(tables, idx)
        return full, jax.vmap(compact_chain, in_axes=(0, None))(full, 8)

    full, small = chains(tables, idx)
    assert full.num_slots == 15 * tables.joints_per_module and small.num_slots == 8
    for i, d in enumerate(designs):
        one, two = (jax.tree.map(lambda x, i=i: np.asarray(x[i]), c) for c in (full, small))
        act = one.active
        assert np.array_equal(two.active, np.arange(8) < d.num_joints)
        assert np.array_equal(two.lower[: d.num_joints], one.lower[act])
        for _ in range(3):  # the same tool pose and sphere centres at random joint values
            q = rng.uniform(-2.0, 2.0, d.num_joints)
            q_full = np.zeros(one.num_slots)
            q_full[act] = q
            q_small = np.zeros(8)
            q_small[: d.num_joints] = q
            for a, b in zip(_np_pose_and_spheres(one, q_full), _np_pose_and_spheres(two, q_small),
                            strict=True):  # fmt: skip
                np.testing.assert_allclose(a, b, atol=2e-6)


def test_search_slots_follow_the_longest_design(library, two_joint_tiny):
    from modarm_jax.reach import search_slots

    assert search_slots(module_tables(library)) == 15  # one slot per module: unchanged
    assert search_slots(module_tables(library), max_modules=8) == 8
    tables2 = module_tables(two_joint_tiny)
    assert tables2.joints_per_module == 2
    assert search_slots(tables2) == 15  # 30 module slots compacted to 15

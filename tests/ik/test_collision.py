"""Collision checks inside solve (boxes, masks, shared and per-target chains) and the solver's
sphere centres against the readable kinematics."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.compiler import compile_chain
from modarm_jax.ik import (
    Boxes,
    IKConfig,
    as_f32_chain,
    lanes_centres,
    lanes_floor_free,
    lanes_frames,
    lanes_sphere_centres,
    pack_chain,
    solve,
)
from modarm_jax.kinematics import sphere_centres

NOFLOOR = IKConfig(floor=False)  # the synthetic chains have no floor


def _per_target(tree, m):
    return jax.tree.map(lambda x: np.broadcast_to(np.asarray(x), (m, *np.shape(x))), tree)


def test_collisions(chain6_spheres):
    ch, p, n = chain6_spheres
    m = len(p)
    # a box enclosing every target: every solution collides
    enclosing = Boxes(lo=p[:, None, :] - 0.05, hi=p[:, None, :] + 0.05, mask=np.ones((m, 1), bool))
    r = solve(ch, p, n, jax.random.key(6), boxes=enclosing, config=NOFLOOR)
    assert not np.any(r.reached) and not np.any(r.collision_free)
    assert np.mean(np.asarray(r.pos_err) < 0.1) > 0.9  # it did converge, but into the box
    # a box around the whole workspace except the base (same shapes: no recompilation)
    big = Boxes(
        lo=np.array([[-3.0, -3.0, 0.2]]), hi=np.array([[3.0, 3.0, 3.0]]), mask=np.ones(1, bool)
    )
    r = solve(ch, p, n, jax.random.key(6), boxes=_per_target(big, m), config=NOFLOOR)
    assert not np.any(r.reached) and not np.any(r.collision_free)
    off = _per_target(big.replace(mask=np.zeros(1, bool)), m)
    r_off = solve(ch, p, n, jax.random.key(6), boxes=off, config=NOFLOOR)
    r_none = solve(ch, p, n, jax.random.key(6), config=NOFLOOR)
    assert np.array_equal(r_off.reached, r_none.reached) and np.all(r_off.collision_free)
    np.testing.assert_array_equal(r_off.q, r_none.q)
    # per-target chains give the same answers as the shared chain
    box = Boxes(
        lo=np.array([[0.3, 0.3, 0.0]]), hi=np.array([[0.6, 0.6, 0.4]]), mask=np.ones(1, bool)
    )
    shared = solve(ch, p, n, jax.random.key(8), boxes=_per_target(box, m), config=NOFLOOR)
    batched = solve(_per_target(ch, m), p, n, jax.random.key(8), boxes=_per_target(box, m),
                    config=NOFLOOR)  # fmt: skip
    np.testing.assert_allclose(shared.q, batched.q, atol=1e-4)
    assert np.array_equal(shared.reached, batched.reached)
    assert np.array_equal(shared.collision_free, batched.collision_free)
    assert 0 < np.sum(shared.reached) and np.sum(shared.collision_free) < m + 1


def test_lane_sphere_centres_match_the_readable_kinematics(library):
    """The solver's sphere centres (packed chain, scan over the slots, polynomial sin/cos)
    equal kinematics.sphere_centres for a shared chain and for one chain per target."""
    long = ["base_pedestal", "shoulder", "bend_90", "elbow", "link_350", "wrist", "gripper"]
    short = ["base_flange", "shoulder", "link_100", "gripper"]
    chains = [as_f32_chain(compile_chain(library.design(n), num_slots=8)) for n in (long, short)]
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.uniform(-3, 3, (2, 2, 8)), jnp.float32)  # [C, B, S]
    # jitted whole (op by op, every primitive would compile on its own)
    lanes = jax.jit(lambda c, q: lanes_sphere_centres(c, pack_chain(c), q))
    ref = jax.jit(jax.vmap(jax.vmap(sphere_centres, (None, 0)), (None, 0)))
    np.testing.assert_allclose(lanes(chains[0], q), ref(chains[0], q), atol=2e-5)
    both = jax.tree.map(lambda *x: jnp.stack(x), *chains)  # per target
    want = jax.jit(jax.vmap(jax.vmap(sphere_centres, (0, 0)), (None, 0)))(both, q)
    np.testing.assert_allclose(lanes(both, q), want, atol=2e-5)


def test_floor_check_of_a_shared_chain_matches_the_sphere_centres(library):
    """lanes_floor_free (lanes-last frames, the solver's path when no box is active), from its
    own frames and from the centres the self-collision check shares (lanes_centres), flags
    the same lanes as the per-lane sphere centres: some sphere moved by a joint below z = 0."""
    names = ["base_pedestal", "shoulder", "bend_90", "elbow", "link_350", "wrist", "gripper"]
    ch = as_f32_chain(compile_chain(library.design(names), num_slots=8))
    q = jnp.asarray(np.random.default_rng(1).uniform(-3, 3, (2, 64, 8)), jnp.float32)

    def both(c, q):
        ct = lanes_sphere_centres(c, pack_chain(c), q)  # [C, B, P, 3]
        moving = (c.sphere_slot > 0) & (c.sphere_radius > 0)
        X = lanes_centres(c, lanes_frames(pack_chain(c), q))
        ref = ~jnp.any(moving & (ct[..., 2] < 0), -1)
        return lanes_floor_free(c, pack_chain(c), q), lanes_floor_free(c, None, q, X), ref

    fast, shared, ref = jax.jit(both)(ch, q)
    np.testing.assert_array_equal(fast, ref)
    np.testing.assert_array_equal(shared, ref)
    assert 0 < np.mean(fast) < 1  # both kinds of lanes occur


@pytest.mark.parametrize("reseeds", [3, 0])
def test_an_empty_box_set_checks_only_the_floor(chain6_spheres, reseeds):
    """Padded boxes that are all masked give what no boxes give, floor included: with the
    physical checks in the solver's loop (re-seed rounds) and after it (none: the floor then
    comes from the sphere centres the self-collision check shares)."""
    ch, p, n = chain6_spheres
    m = len(p)
    cfg = IKConfig(physical_reseeds=reseeds)
    off = Boxes(lo=np.zeros((m, 2, 3)), hi=np.ones((m, 2, 3)), mask=np.zeros((m, 2), bool))
    r_off = solve(ch, p, n, jax.random.key(3), boxes=off, config=cfg)
    r_none = solve(ch, p, n, jax.random.key(3), config=cfg)
    assert 0 < np.mean(r_none.collision_free) < 1  # the floor check flags some lanes, not all
    for name in ("reached", "collision_free", "self_collision_free", "torque_ratio", "q"):
        np.testing.assert_array_equal(getattr(r_off, name), getattr(r_none, name))

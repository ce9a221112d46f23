"""The self-collision pair list of a shared chain: a pair it leaves out never comes within
reach at any joint values (sampled over full turns, the joint limits ignored as the bound
ignores them), and the solver's check on the list flags exactly what the all-pairs check
flags."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import designs_with_joints

from modarm_jax.compiler import compile_chain
from modarm_jax.ik import as_f32_chain, lanes_self_free, pack_chain
from modarm_jax.kinematics import (
    PAIR_BUCKETS,
    pair_rule,
    sphere_centres,
    trim_spheres,
    with_self_pairs,
)
from modarm_jax.kinematics import pairs as pairs_mod

SLOTS = 8
DEMO = ["base_pedestal", "shoulder", "elbow", "link_500", "elbow", "link_350", "wrist", "elbow",
        "gripper"]  # fmt: skip

_centres = jax.jit(jax.vmap(sphere_centres, in_axes=(None, 0)))
_self_free = jax.jit(lambda c, q, m: lanes_self_free(c, pack_chain(c), q, m))


@pytest.fixture(scope="module")
def chains(library):
    """The demo design and random designs of the bundled library with 2..8 joints."""
    designs = designs_with_joints(library, DEMO, 6, seed=3, max_joints=SLOTS)
    return [trim_spheres([compile_chain(d, SLOTS)])[0] for d in designs]


def _rule_pairs(c):
    rad, mod, slot = (np.asarray(x) for x in (c.sphere_radius, c.sphere_module, c.sphere_slot))
    a, b = np.triu_indices(rad.shape[0], 1)
    keep = pair_rule(mod[a], mod[b], slot[a], slot[b], rad[a], rad[b])
    return a[keep], b[keep]


def _listed(c):
    p = np.asarray(c.sphere_pairs)
    p = p[p[:, 0] != p[:, 1]]
    return {(min(a, b), max(a, b)) for a, b in p}


def test_left_out_pairs_never_come_within_reach(chains):
    rng = np.random.default_rng(0)
    left_out = listed = 0
    for c in chains:
        a, b = _rule_pairs(c)
        kept = _listed(with_self_pairs(c))
        out = np.array([(i, j) not in kept for i, j in zip(a, b, strict=True)])
        reach = np.asarray(c.sphere_radius)[a] + np.asarray(c.sphere_radius)[b]
        q = rng.uniform(-np.pi, np.pi, (2048, SLOTS)) * np.asarray(c.active)
        x = np.asarray(_centres(as_f32_chain(c), jnp.asarray(q, jnp.float32)))
        gap = np.sqrt(np.sum((x[:, a] - x[:, b]) ** 2, axis=-1)).min(axis=0) - reach
        # pairs that overlap at q = 0 touch by construction: left out by the zero-pose rule
        x0 = np.asarray(_centres(as_f32_chain(c), jnp.zeros((1, SLOTS), jnp.float32)))[0]
        gap0 = np.sqrt(np.sum((x0[a] - x0[b]) ** 2, axis=-1)) - reach
        touching = gap0 < -1e-3
        assert np.all(out[touching]), "a pair overlapping at q = 0 was listed"
        assert np.all(gap[out & ~touching & (gap0 > 1e-3)] > 0.0), "a left-out pair touched"
        left_out += int(out.sum())
        listed += len(kept)
    assert left_out > listed  # the bound leaves out most pairs: the list is worth having


@pytest.mark.parametrize("margin", [0.0, 0.03])
def test_listed_check_equals_the_all_pairs_check(chains, margin):
    """On poses drawn to fold the arm (full turns), including padded spheres and a margin."""
    rng = np.random.default_rng(1)
    flagged = 0
    for c in chains:
        q = jnp.asarray(rng.uniform(-np.pi, np.pi, (1, 512, SLOTS)) * np.asarray(c.active))
        q = q.astype(jnp.float32)
        listed = as_f32_chain(with_self_pairs(c, margin))
        assert listed.sphere_pairs is not None
        every = listed.replace(sphere_pairs=None)
        free = np.asarray(_self_free(listed, q, margin))
        np.testing.assert_array_equal(free, np.asarray(_self_free(every, q, margin)))
        flagged += int((~free).sum())
    assert flagged > 0  # some poses self-collide: the comparison is not all-True


def test_pair_list_pads_to_a_bucket_or_leaves_the_check_to_all_pairs(chains, monkeypatch):
    c = chains[0]
    pairs = np.asarray(with_self_pairs(c).sphere_pairs)
    n = len(_listed(with_self_pairs(c)))
    assert pairs.shape == (next(k for k in PAIR_BUCKETS if k >= n), 2)
    assert np.all(pairs[n:] == 0) and np.all(pairs[:n, 0] != pairs[:n, 1])
    monkeypatch.setattr(pairs_mod, "PAIR_BUCKETS", (n - 1,))
    assert with_self_pairs(c).sphere_pairs is None


@pytest.mark.parametrize("margin", [0.0, 0.03])
def test_per_target_lists_flag_what_all_pairs_flag(chains, margin):
    """One chain and pair list per target (a multi-design evaluate): the lanes cycle through
    the designs, and the listed check equals the all-pairs check lane by lane."""
    from modarm_jax.host import tree_take
    from modarm_jax.reach.evaluation import MULTI_PAIRS, _stack_np, _with_pair_lists

    cs = [as_f32_chain(c) for c in chains]
    stacked = _with_pair_lists(_stack_np(cs), cs, margin, fixed=False)
    assert stacked.sphere_pairs.shape == (len(cs), MULTI_PAIRS, 2)
    lanes = np.arange(256) % len(cs)
    listed = tree_take(stacked, lanes)
    every = listed.replace(sphere_pairs=None)
    rng = np.random.default_rng(4)
    active = np.asarray(listed.active)  # [B, S]
    q = jnp.asarray(rng.uniform(-np.pi, np.pi, (2, 256, SLOTS)) * active, jnp.float32)
    free = np.asarray(_self_free(listed, q, margin))
    np.testing.assert_array_equal(free, np.asarray(_self_free(every, q, margin)))
    assert 0 < (~free).sum() < free.size

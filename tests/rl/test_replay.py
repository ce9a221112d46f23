"""Replay: importance weights and priorities on hand-worked numbers, the compact transition
encoding (round trip through the design environment, 1e6 transitions in under 1 GB)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.rl import EnvParams, make_env, make_toy_reach_fn, replay, sumtree, toy_module_table

SLOTS = 4
PARAMS = EnvParams(w_j=0.2, w_m=1.0, target_low=(0.3, 0.0, 0.4), target_high=(0.3, 0.0, 0.4))


@pytest.fixture(scope="module")
def env():
    table, lengths = toy_module_table()
    e = make_env(table, make_toy_reach_fn(table, lengths), num_slots=SLOTS)
    return e, jax.jit(e.reset), jax.jit(e.step), jax.jit(e.action_mask)


def test_importance_weights_by_hand():
    # N = 10, P = [0.1, 0.4, 0.25, 0], beta = 0.5: (N P)^-beta = [1, 0.5, 0.6325], max = 1
    w = replay.importance_weights(jnp.array([0.1, 0.4, 0.25, 0.0]), 10.0, 0.5)
    np.testing.assert_allclose(w, [1.0, 0.5, 1 / np.sqrt(2.5), 0.0], rtol=1e-6)
    w = replay.importance_weights(jnp.array([0.2, 0.4]), 5.0, 1.0)  # [1, 0.5] / 1
    np.testing.assert_allclose(w, [1.0, 0.5], rtol=1e-6)
    assert np.all(np.isfinite(replay.importance_weights(jnp.zeros(3), 0.0, 0.6)))


def test_priorities_and_max_priority_insertion():
    rep = replay.init(5, {"x": jnp.zeros(())}, prioritized=True)
    rep = replay.add(rep, {"x": jnp.arange(3.0)})
    np.testing.assert_array_equal(sumtree.get(rep.tree, jnp.arange(5)), [1, 1, 1, 0, 0])
    # p = (|delta| + eps)^alpha, eps = 1, alpha = 0.5: [1, sqrt 2, 2]
    rep = replay.update_priorities(rep, jnp.array([0, 1, 2]), jnp.array([0.0, -1.0, 3.0]), 0.5, 1.0)
    np.testing.assert_allclose(sumtree.get(rep.tree, jnp.arange(3)), [1, np.sqrt(2), 2], rtol=1e-6)
    assert float(rep.max_priority) == 2.0
    rep = replay.add(rep, {"x": jnp.array([7.0, 8.0, 9.0])})  # wraps: slots 3, 4, 0
    np.testing.assert_allclose(sumtree.get(rep.tree, jnp.arange(5)), [2, np.sqrt(2), 2, 2, 2])
    np.testing.assert_array_equal(rep.storage["x"], [9, 1, 2, 7, 8])
    items, idx, w = replay.sample(rep, jax.random.key(0), 4, beta=1.0)
    np.testing.assert_array_equal(items["x"], rep.storage["x"][idx])
    p = np.asarray(sumtree.get(rep.tree, idx)) / float(sumtree.total(rep.tree))
    expected = (5 * p) ** -1.0
    np.testing.assert_allclose(w, expected / expected.max(), rtol=1e-5)
    # uniform replay: weights 1, priorities ignored
    uni = replay.add(replay.init(5, {"x": jnp.zeros(())}, prioritized=False), {"x": jnp.ones(2)})
    items, idx, w = replay.sample(uni, jax.random.key(0), 6)
    assert set(np.asarray(idx).tolist()) <= {0, 1}
    np.testing.assert_array_equal(w, np.ones(6))
    assert replay.update_priorities(uni, idx, jnp.ones(6), 0.5) is uni


def test_compact_transitions_fit_1e6_in_1gb():
    example = replay.transition_example(15, (8, 8, 4))
    shapes = jax.eval_shape(lambda: replay.init(1_000_000, example))  # no allocation
    total = replay.total_bytes(shapes)
    per = replay.bytes_per_transition(shapes)
    assert total < 1e9
    assert 77 <= per <= 90  # 77 bytes of item + ~8 bytes of tree


def test_compact_transition_roundtrip(env):
    e, reset, step, _ = env
    params = PARAMS.replace(p_o=0.3)
    obs, state = reset(jax.random.key(0), params)
    obs, state, *_ = step(jax.random.key(1), state, jnp.int32(0), params)  # config [0, -1, ...]
    next_obs, *_ = step(jax.random.key(2), state, jnp.int32(3), params)
    item = jax.jit(replay.encode_transition)(obs, jnp.int32(3), 0.0, False)
    assert item["config"].dtype == jnp.int8 and item["occupancy"].shape == (32,)
    decode = jax.jit(lambda it: replay.decode_transition(it, e.grid_shape, e.action_mask))
    d_obs, a, r, done, d_next = decode(item)
    for x, y in zip(jax.tree.leaves(d_obs), jax.tree.leaves(obs), strict=True):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(jax.tree.leaves(d_next), jax.tree.leaves(next_obs), strict=True):
        np.testing.assert_array_equal(x, y)
    assert int(a) == 3 and not bool(done) and float(r) == 0.0

"""SumTree: structure invariants, sampling frequencies, duplicates, zero priorities, jit."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from modarm_jax.rl import sumtree

CAPS = (5, 40)  # one and two levels above the leaves, partly filled blocks (1: tested separately)
BATCH = 4  # one batch size everywhere, so each capacity compiles once


@pytest.fixture(scope="module")
def jitted():
    sample = jax.jit(sumtree.sample, static_argnums=2)
    return {
        "update": jax.jit(sumtree.update),
        "add": jax.jit(sumtree.add),
        "sample": sample,
        # many stratified batches of BATCH at once: [K] keys -> [K, BATCH]
        "sample_many": jax.jit(jax.vmap(sumtree.sample, (None, 0, None)), static_argnums=2),
    }


def check_tree(state: sumtree.SumTreeState) -> None:
    """Every internal node is exactly the float32 left-to-right sum of its children, and the
    padding after each level is 0."""
    nodes = np.asarray(state.nodes)
    sizes, offsets = sumtree.layout(state.capacity)
    k = sumtree.ARITY
    assert nodes.shape == (offsets[-1] + 1,)
    for lvl in range(1, len(sizes)):
        child = nodes[offsets[lvl - 1] : offsets[lvl]]
        assert np.all(child[sizes[lvl - 1] :] == 0), "padding written"
        for i in range(sizes[lvl]):
            acc = np.float32(0)
            for x in child[k * i : k * i + k]:
                acc = np.float32(acc + x)
            assert nodes[offsets[lvl] + i] == acc, (lvl, i)
    assert np.all(nodes >= 0)


ops = st.lists(
    st.tuples(
        st.booleans(),  # True: add, False: update
        st.lists(st.integers(0, 39), min_size=BATCH, max_size=BATCH),
        st.lists(
            st.one_of(st.just(0.0), st.floats(0.125, 1024.0, width=32)),
            min_size=BATCH,
            max_size=BATCH,
        ),
    ),
    min_size=1,
    max_size=6,
)


@settings(max_examples=25, deadline=None)
@given(cap=st.sampled_from(CAPS), seq=ops)
def test_parents_are_sums_of_children(jitted, cap, seq):
    state = sumtree.init(cap)
    ref = np.zeros(cap, np.float32)
    cursor = 0
    for is_add, idx, prio in seq:
        idx = [i % cap for i in idx]
        if is_add:
            state, written = jitted["add"](state, jnp.array(prio, jnp.float32))
            for j, p in enumerate(prio):
                ref[(cursor + j) % cap] = p
            assert np.array_equal(np.asarray(written), (cursor + np.arange(BATCH)) % cap)
            cursor = (cursor + BATCH) % cap
        else:
            state = jitted["update"](state, jnp.array(idx), jnp.array(prio, jnp.float32))
            for i, p in zip(idx, prio, strict=True):
                ref[i] = p  # sequential semantics: last write wins
        check_tree(state)
        np.testing.assert_array_equal(np.asarray(sumtree.get(state, jnp.arange(cap))), ref)
        np.testing.assert_allclose(float(sumtree.total(state)), ref.sum(), rtol=1e-5)


def test_batched_update_equals_sequential_with_duplicates(jitted):
    cap = 5
    state, _ = jitted["add"](sumtree.init(cap), jnp.arange(1.0, 5.0))
    idx = jnp.array([3, 1, 3, 1])
    prio = jnp.array([10.0, 20.0, 30.0, 5.0])
    batched = jitted["update"](state, idx, prio)
    seq = state
    for i, p in zip(idx, prio, strict=True):  # one at a time, padded with a no-op rewrite of 0
        seq = jitted["update"](seq, jnp.array([0, 0, 0, i]), jnp.array([1.0, 1.0, 1.0, p]))
    np.testing.assert_array_equal(np.asarray(batched.nodes), np.asarray(seq.nodes))
    leaves = np.asarray(sumtree.get(batched, jnp.arange(cap)))
    np.testing.assert_array_equal(leaves, [1, 5, 3, 30, 0])
    check_tree(batched)


@pytest.mark.parametrize("cap", [40])
def test_sampled_frequencies_match_priorities(jitted, cap):
    rng = np.random.default_rng(0)
    prio = rng.uniform(0.5, 3.0, cap).astype(np.float32).astype(np.float64)
    prio[1] = 0.0  # one empty slot
    state, _ = jitted["add"](sumtree.init(cap), jnp.asarray(prio, jnp.float32))
    keys = jax.random.split(jax.random.key(0), 500)
    idx, p = jitted["sample_many"](state, keys, BATCH)
    idx = np.asarray(idx).ravel()
    assert np.all(prio[idx] > 0)
    np.testing.assert_array_equal(np.asarray(p).ravel(), prio[idx].astype(np.float32))
    counts = np.bincount(idx, minlength=cap)
    nz = prio > 0
    expected = prio[nz] / prio.sum() * idx.size
    _, pval = stats.chisquare(counts[nz], expected)
    assert pval > 1e-3, (counts, expected)


def test_zero_priority_slots_never_sampled_after_large_values(jitted):
    """Big values set then cleared must not leave drift that lets empty slots be drawn."""
    cap = 40
    state = sumtree.init(cap)
    for _ in range(3):
        state, _ = jitted["add"](state, jnp.array([1e8, 3e7, 1.5e8, 7e6]))
    for start in range(0, cap, BATCH):
        state = jitted["update"](state, jnp.arange(start, start + BATCH), jnp.zeros(BATCH))
    state = jitted["update"](state, jnp.array([4, 9, 4, 9]), jnp.array([1e-6, 1e-6, 1e-6, 3e-6]))
    check_tree(state)
    np.testing.assert_allclose(float(sumtree.total(state)), 4e-6, rtol=1e-6)
    idx, p = jitted["sample_many"](state, jax.random.split(jax.random.key(1), 64), BATCH)
    assert set(np.asarray(idx).ravel().tolist()) == {4, 9}
    assert np.all(np.asarray(p) > 0)
    # the boundary value u * total == total must also land on a non-empty leaf
    slot, _, _ = sumtree._descend(state.nodes, cap, jnp.array([0.0, 4e-6, 1.0]))
    assert set(np.asarray(slot).tolist()) <= {4, 9}


def test_zero_total_and_tiny_trees(jitted):
    state = sumtree.init(12)
    assert float(sumtree.total(state)) == 0.0
    idx, p = jitted["sample"](state, jax.random.key(0), BATCH)
    assert np.all(np.asarray(p) == 0)  # callers must guard on total > 0
    one, _ = sumtree.add(sumtree.init(1), jnp.array([2.0]))  # eager
    idx, p = sumtree.sample(one, jax.random.key(0), 3)
    assert np.all(np.asarray(idx) == 0) and np.all(np.asarray(p) == 2.0)
    with pytest.raises(ValueError):
        sumtree.init(0)
    # negative / NaN priorities are stored as 0
    s = jitted["update"](sumtree.init(5), jnp.array([0, 1, 2, 3]), jnp.array([-1.0, jnp.nan, 2, 0]))
    np.testing.assert_array_equal(np.asarray(sumtree.get(s, jnp.arange(5))), [0, 0, 2, 0, 0])
    # out-of-range slots are ignored (not written into padding or parents), inf is clipped
    s = jitted["update"](
        sumtree.init(5), jnp.array([-1, 5, 17, 2]), jnp.array([1.0, 2, 3, jnp.inf])
    )
    np.testing.assert_array_equal(
        np.asarray(sumtree.get(s, jnp.arange(5))), np.float32([0, 0, sumtree.MAX_PRIORITY, 0, 0])
    )
    check_tree(s)


def test_add_wraps_and_tracks_size(jitted):
    state = sumtree.init(5)
    for _ in range(3):
        state, written = jitted["add"](state, jnp.ones(BATCH))
    assert int(state.size) == 5 and int(state.cursor) == (3 * BATCH) % 5
    assert np.asarray(written).tolist() == [3, 4, 0, 1]


def test_jit_and_eager_agree(jitted):
    idx, prio = jnp.array([4, 0, 2, 4]), jnp.array([1.0, 2.0, 3.0, 4.0])
    eager = sumtree.update(sumtree.init(5), idx, prio)
    jit = jitted["update"](sumtree.init(5), idx, prio)
    np.testing.assert_array_equal(np.asarray(eager.nodes), np.asarray(jit.nodes))
    key = jax.random.key(3)
    a = sumtree.sample(eager, key, BATCH)
    b = jitted["sample"](eager, key, BATCH)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))

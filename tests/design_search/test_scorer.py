"""The batched scorer: each design scored once, per-call keys fold_in(key, call)."""

from __future__ import annotations

import numpy as np
from helpers import BATCH, MAXM

from modarm_jax.design_search import GAConfig, search


def test_no_design_is_scored_twice(tiny_library, tasks, monkeypatch):
    from modarm_jax.design_search import scorer as s

    real, seen = s.score_batch, []

    def record(sc, names):
        seen.extend(names)
        real(sc, names)

    monkeypatch.setattr(s, "score_batch", record)
    r = search(tasks, tiny_library, "ga", max_modules=MAXM, budget=100, batch_sizes=BATCH, key=5,
               ga=GAConfig(population=16))  # fmt: skip
    assert len(seen) == len(set(seen)) == r.num_evaluated <= 100


def test_scorer_keys_equal_eager_fold_in():
    """The scorer derives its per-call keys 64 at a time; they are fold_in(key, call)."""
    import jax

    from modarm_jax.design_search import scorer as ds

    for key in (jax.random.PRNGKey(3), jax.random.key(3), jax.random.key(3, impl="rbg")):
        block = np.asarray(ds.fold_in_block(key, 64))
        for i in (0, 5, 63):
            want = jax.random.fold_in(key, 64 + i)
            if jax.dtypes.issubdtype(want.dtype, jax.dtypes.prng_key):
                want = jax.random.key_data(want)
            np.testing.assert_array_equal(block[i], np.asarray(want))
    typed = jax.random.key(3, impl="rbg")  # the scorer hands on a key of the same kind
    sc = ds.Scorer(*([None] * 9), key=typed, w_j=0.0, w_m=0.0, batch_sizes=(1,), budget=1)
    k = sc.next_key()
    assert jax.random.key_impl(k) == jax.random.key_impl(typed)
    np.testing.assert_array_equal(
        jax.random.key_data(k), jax.random.key_data(jax.random.fold_in(typed, 0))
    )

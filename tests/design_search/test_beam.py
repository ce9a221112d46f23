"""The Q-guided beam search follows its Q-function, and the task features a Q-network sees."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import BATCH, KNOWN, MAXM

from modarm_jax.design_search import beam_search, search, task_features
from modarm_jax.errors import ModarmError
from modarm_jax.tasks import make_tasks


def test_beam_search_follows_the_q_function(tiny_library, tasks, exhaustive):
    from modarm_jax.kinematics import module_tables

    tables = module_tables(tiny_library)
    want = jnp.asarray([tiny_library.index(n) for n in KNOWN] + [-1] * 10, jnp.int32)
    M = len(tiny_library.modules)

    def q_fn(partial, feats):  # hand-made: Q = 1 on the way to KNOWN, 0.5 elsewhere
        # the two tasks, padded by search to a task bucket with weight 0
        T = feats.task.shape[0]
        assert feats.task.shape == (T, 6) and feats.occupancy.shape == (T, 8, 8, 4)
        assert np.allclose(np.asarray(feats.weight), [0.5, 0.5] + [0.0] * (T - 2))
        n = jnp.sum(partial >= 0, axis=1)
        prefix = jnp.all((partial == want[None]) | (partial < 0), axis=1)
        nxt = want[jnp.clip(n, 0, 14)]
        hit = prefix[:, None] & (jnp.arange(M)[None, :] == nxt[:, None])
        return jnp.where(hit, 1.0, 0.5)

    res = beam_search(q_fn, tables, tasks, beam_width=4, max_modules=MAXM)
    first = tuple(tiny_library.names[i] for i in res.modules[0] if i >= 0)
    assert first == KNOWN and np.all(np.diff(res.value) <= 0)
    for row in res.modules:
        tiny_library.design([tiny_library.names[i] for i in row if i >= 0])
    r = search(tasks, tiny_library, "ddqn", q_fn=q_fn, beam_width=4, budget=16,
               max_modules=MAXM, batch_sizes=BATCH)  # fmt: skip
    assert r.design == KNOWN and r.feasible and r.num_evaluated <= 16
    # beam only: at most the beam's complete designs; refine: a seeded GA spends the rest
    r0 = search(tasks, tiny_library, "ddqn", q_fn=q_fn, beam_width=4, budget=150, refine=0.0,
                max_modules=MAXM, batch_sizes=BATCH)  # fmt: skip
    r1 = search(tasks, tiny_library, "ddqn", q_fn=q_fn, beam_width=4, budget=150, refine=0.5,
                max_modules=MAXM, batch_sizes=BATCH)  # fmt: skip
    assert r0.num_evaluated <= len(res.modules) + 1 < 150
    assert r1.num_evaluated > 75 and r1.design == KNOWN
    with pytest.raises(ModarmError, match="refine"):
        search(tasks, tiny_library, "ddqn", q_fn=q_fn, refine=1.0)
    with pytest.raises(ModarmError, match="networks/ddqn_per"):
        search(tasks, tiny_library, "ddqn")  # no bundled network in the test library
    with pytest.raises(ModarmError, match="q_fn or checkpoint"):
        search(tasks, tiny_library, "ddqn", q_fn=q_fn, checkpoint="somewhere")
    with pytest.raises(ModarmError, match="only for method 'ddqn'"):
        search(tasks, tiny_library, "ga", checkpoint="somewhere")
    with pytest.raises(ModarmError, match="train_preset"):
        search(tasks, tiny_library, "ddqn", train_preset="huge")
    with pytest.raises(ModarmError, match="not a training run"):
        search(tasks, tiny_library, "ddqn", checkpoint=tiny_library.path)


def test_task_features_occupancy():
    t = make_tasks([[0.3, 0.3, 0.5]], [[0, 0, 1]], obstacles=[[0.625, 0.625, 0.375]])
    f = task_features(t)
    assert f.task.shape == (1, 6) and int(f.occupancy.sum()) == 1
    assert bool(f.occupancy[0, 6, 6, 1])

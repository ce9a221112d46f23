"""Blocks: points trained in one vmapped program equal the same points trained alone (the
padding of a block equal to its point)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from modarm_jax.rl import (
    EnvParams,
    HParams,
    TrainConfig,
    make_env,
    make_toy_reach_fn,
    run_training,
    toy_module_table,
)
from modarm_jax.sweep import train_points

SMALL = TrainConfig(
    num_envs=2, num_rounds=2, actions_per_round=20, replay_capacity=80, batch_size=8,
    learning_starts=6, target_sync_period=8, hidden=16, embed=8, chunk_size=20,
)  # fmt: skip


@pytest.fixture(scope="module")
def toy_env():
    table, lengths = toy_module_table()
    return make_env(table, make_toy_reach_fn(table, lengths), num_slots=6)


@pytest.mark.slow  # compiles a vmapped block and a single run (~30 s)
def test_vmapped_points_equal_the_same_points_trained_alone(toy_env):
    hps = [
        HParams(learning_rate=1e-3, alpha=0.6, eps_decay=1e-2),
        HParams(learning_rate=3e-4, beta=0.9, eps_decay=2e-2, env=EnvParams(w_m=0.3)),
    ]
    # a padded block: [a, b, b], seeds 0, 1, 1 (the padding repeats the last point)
    params, metrics, _ = train_points(toy_env, SMALL, [hps[0], hps[1], hps[1]], [0, 1, 1])
    assert metrics["loss"].shape == (3, SMALL.num_iterations)
    for i, (hp, seed) in enumerate([(hps[0], 0), (hps[1], 1)]):
        chunks = []
        state, _ = run_training(
            SMALL, hp, jax.random.PRNGKey(seed), env=toy_env, progress=False,
            callback=lambda c, s, summ, m, chunks=chunks: chunks.append(m),
        )  # fmt: skip
        alone = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
        for k in ("episodes", "successes", "learned"):
            np.testing.assert_array_equal(metrics[k][i], alone[k], err_msg=k)
        for k in ("loss", "return_sum", "max_q", "epsilon"):
            np.testing.assert_allclose(metrics[k][i], alone[k], rtol=1e-4, atol=1e-5, err_msg=k)
        jax.tree.map(
            lambda a, b, i=i: np.testing.assert_allclose(a[i], b, rtol=1e-4, atol=1e-5),
            params, jax.device_get(state.params),
        )  # fmt: skip
    assert metrics["learned"].any()
    np.testing.assert_array_equal(metrics["loss"][1], metrics["loss"][2])  # padding = its point

"""Learner: learns the known-optimal design of a toy library, determinism, vmapped train,
the algorithms and the paper's settings, the compiled iteration updates the replay in place."""

from __future__ import annotations

import dataclasses
import itertools
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.rl import (
    NUM_SLOTS,
    PAPER_CONFIG,
    PAPER_HPARAMS,
    EnvParams,
    HParams,
    TrainConfig,
    compiler_options,
    epsilon,
    greedy_design,
    make_env,
    make_toy_reach_fn,
    make_train,
    make_train_fns,
    run_training,
    toy_module_table,
)

SLOTS = 6
TARGET = (0.42, 0.0, 0.56)  # |target| = 0.7 m
W_J, W_M = 0.2, 1.0
HP = HParams(
    learning_rate=1e-3,
    eps_decay=1.0 / 600,
    env=EnvParams(w_j=W_J, w_m=W_M, p_o=0.0, target_low=TARGET, target_high=TARGET),
)
LEARN = TrainConfig(
    num_envs=16,
    num_rounds=2,
    actions_per_round=400,
    replay_capacity=16 * 800,
    batch_size=64,
    learning_starts=50,
    target_sync_period=50,
    hidden=64,
    embed=32,
    chunk_size=400,
)
SMALL = TrainConfig(
    num_envs=2,
    num_rounds=1,
    actions_per_round=40,
    replay_capacity=96,
    batch_size=8,
    learning_starts=10,
    target_sync_period=8,
    hidden=16,
    embed=8,
)


@pytest.fixture(scope="module")
def toy():
    table, lengths = toy_module_table()
    env = make_env(table, make_toy_reach_fn(table, lengths), num_slots=SLOTS)
    return table, lengths, env


def enumerate_designs(table, lengths):
    """All valid designs (base, middles..., end-effector) within SLOTS modules and their F."""
    mass, nj = np.asarray(table.mass), np.asarray(table.num_joints)
    bases = np.flatnonzero(np.asarray(table.is_base))
    ees = np.flatnonzero(np.asarray(table.is_end_effector))
    middles = [m for m in range(len(mass)) if m not in bases and m not in ees]
    out = []
    for b, e in itertools.product(bases, ees):
        for k in range(SLOTS - 1):
            for mid in itertools.product(middles, repeat=k):
                d = [int(b), *mid, int(e)]
                J, M, L = nj[d].sum(), mass[d].sum(), lengths[d].sum()
                reached = J >= 2 and L >= np.linalg.norm(TARGET)
                out.append((10.0 * reached - W_J * J - W_M * M, d))
    return sorted(out, key=lambda x: -x[0])


@pytest.fixture(scope="module")
def learned(toy):
    _, _, env = toy
    summaries = []
    state, history = run_training(
        LEARN,
        HP,
        jax.random.key(0),
        callback=lambda i, s, m, _: summaries.append((i, int(s.step), m)),
        env=env,
        progress=False,
    )
    return state, history, summaries


def test_learns_the_enumerated_optimal_design(toy, learned):
    table, lengths, env = toy
    ranked = enumerate_designs(table, lengths)
    (best_f, best), (second_f, _) = ranked[0], ranked[1]
    assert best == [0, 2, 2, 6] and best_f - second_f > 0.25  # unique optimum, clear gap
    assert len(ranked) == 682  # a uniformly random rollout builds it with probability 1/250
    state, history, summaries = learned
    assert [(i, s) for i, s, _ in summaries] == [(0, 400), (1, 800)]
    assert history[-1]["success"] > 0.8 and np.isfinite(history[-1]["loss"])
    obs, _ = env.reset(jax.random.key(7), HP.env)
    design = greedy_design(state.params, table, obs.task, obs.occupancy)
    np.testing.assert_array_equal(design, best + [-1] * (SLOTS - len(best)))


def test_same_seed_same_result(toy, learned):
    _, _, env = toy
    state, history, _ = learned
    state2, history2 = run_training(LEARN, HP, jax.random.key(0), env=env, progress=False)
    for a, b in zip(jax.tree.leaves(state.params), jax.tree.leaves(state2.params), strict=True):
        np.testing.assert_array_equal(a, b)
    assert history == [
        {**h, "steps_per_s": history[i]["steps_per_s"]} for i, h in enumerate(history2)
    ]


@pytest.mark.slow  # compiles the vmapped training program (~30 s)
def test_vmap_over_seeds_and_hparams_equals_single_point(toy):
    _, _, env = toy
    train = make_train(SMALL, env)
    hps = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * 2), HP)
    hps = hps.replace(learning_rate=jnp.array([1e-3, 3e-3]), gamma=jnp.array([0.9, 0.95]))
    keys = jax.random.split(jax.random.key(1), 2)
    opts = compiler_options()  # run_training's XLA options (LLVM -O1 on CPU: faster compile)
    batched = jax.jit(
        jax.vmap(jax.vmap(train, in_axes=(0, None)), in_axes=(None, 0)), compiler_options=opts
    )
    state_b, metrics_b = batched(keys, hps)
    assert metrics_b["loss"].shape == (2, 2, SMALL.num_iterations)
    assert bool(jnp.all(metrics_b["learned"][..., -1]))
    point = jax.tree.map(lambda x: x[1], hps)
    state_1, metrics_1 = jax.jit(train, compiler_options=opts)(keys[0], point)
    for a, b in zip(jax.tree.leaves(state_1.params), jax.tree.leaves(state_b.params), strict=True):
        np.testing.assert_allclose(a, b[1, 0], rtol=1e-4, atol=1e-6)
    np.testing.assert_array_equal(metrics_1["episodes"], metrics_b["episodes"][1, 0])
    np.testing.assert_allclose(metrics_1["loss"], metrics_b["loss"][1, 0], rtol=1e-4, atol=1e-6)
    # different seeds / hparams really differ
    assert not np.allclose(metrics_b["loss"][0, 0], metrics_b["loss"][0, 1])
    assert not np.allclose(metrics_b["loss"][0, 0], metrics_b["loss"][1, 0])


@pytest.mark.parametrize("algo", ["dqn", "ddqn", "ddqn_per"])
def test_algos_one_flag_apart(toy, algo):
    _, _, env = toy
    fns = make_train_fns(TrainConfig(**{**SMALL.__dict__, "algo": algo}), env)
    state = jax.eval_shape(fns.init, jax.random.key(0), HP)  # traces, no compile
    assert state.replay.prioritized == (algo == "ddqn_per")
    with pytest.raises(ValueError):
        TrainConfig(algo="rainbow")


def test_paper_preset_and_epsilon_schedule():
    c, h = PAPER_CONFIG, PAPER_HPARAMS
    assert (c.num_rounds, c.actions_per_round, c.replay_capacity, c.batch_size) == (
        100,
        150,
        1_000_000,
        12,
    )
    assert (c.learning_starts, c.target_sync_period, NUM_SLOTS) == (120, 100, 15)
    assert (h.gamma, h.learning_rate, h.alpha, h.beta) == (0.95, 2.5e-4, 0.4, 0.6)
    eps = epsilon(h, jnp.array([0, 1000, 9000, 15000]))
    np.testing.assert_allclose(eps, [1.0, 0.9, 0.1, 0.1], rtol=1e-6)


@pytest.mark.perf
def test_iteration_does_not_copy_the_replay(toy):
    """The compiled training iteration updates the replay in place. (A lax.cond around the
    learner, a separate read of the SumTree, or sampling fused with the add each made XLA:CPU
    copy the whole buffer or tree every iteration: ~6 ms per step with the 1e6 replay.)"""
    _, _, env = toy
    cap = 5003  # a size no other array has
    config = dataclasses.replace(LEARN, replay_capacity=cap, num_envs=2)
    fns = make_train_fns(config, env)
    state = jax.eval_shape(fns.init, jax.random.key(0), HP)
    hlo = jax.jit(fns.run, static_argnums=2, donate_argnums=0).lower(state, HP, 2).compile()
    copies = [
        line.strip()[:120]
        for line in hlo.as_text().splitlines()
        if " copy(" in line and re.search(rf"\[({cap}|{2 * cap - 1})[,\]]", line)
    ]
    assert not copies, copies

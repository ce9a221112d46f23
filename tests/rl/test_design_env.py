"""The design environment on a real module library: its batched reach test equals the vmapped
one-design test, and the trainer learns on it: on a tiny library and one fixed task, whose
optimal design is known by enumerating every design with the same batched IK, the greedy policy
builds exactly that design."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import mujoco_fk
from urdfs import active, base, gripper, link, write_library

from modarm_jax import make_tasks
from modarm_jax.compiler import design_mjcf
from modarm_jax.ik import Boxes, IKConfig, IKParams
from modarm_jax.kinematics import module_tables
from modarm_jax.library import load_library
from modarm_jax.reach import make_reach_batch_fn, make_reach_fn, reach_batch
from modarm_jax.rl import (
    EnvParams,
    HParams,
    TrainConfig,
    greedy_design,
    make_design_env,
    make_train_fns,
    run_training,
)


def _library(tmp_path):
    mods = {
        "base": base(),
        "roll": active("roll", axis="0 0 1"),
        "pitch": active("pitch", axis="0 1 0", lower=-2.0, upper=2.0),
        "link_300": link("link_300", 0.3),
        "gripper": gripper(),
    }
    return load_library(write_library(tmp_path / "lib", mods))


def _target(lib):
    d = lib.design(["base", "roll", "pitch", "link_300", "gripper"])
    m = mujoco.MjModel.from_xml_string(design_mjcf(d))
    data = mujoco.MjData(m)
    data.qpos[:] = [0.6, 0.9]
    mujoco.mj_kinematics(m, data)
    return data.site_xpos[0].copy(), data.site_xmat[0].reshape(3, 3)[:, 2].copy()


def fns_init(config, env, hp):
    return make_train_fns(config, env).init(jax.random.PRNGKey(0), hp).params


@pytest.mark.slow
def test_greedy_policy_builds_the_enumerated_optimum(tmp_path):
    lib = _library(tmp_path)
    p, n = _target(lib)
    tasks = make_tasks([p], [n])
    env, tables = make_design_env(lib, IKConfig(restarts=4), tasks=tasks)
    # ground truth: every design base + up to 5 middle modules + gripper, same IK
    names = lib.names
    b, g = names.index("base"), names.index("gripper")
    mids = [names.index(x) for x in ("roll", "pitch", "link_300")]
    designs = [[b, *m, g] for k in range(6) for m in itertools.product(mids, repeat=k)]
    idx = np.full((len(designs), 15), -1, np.int32)
    for i, d in enumerate(designs):
        idx[i, : len(d)] = d
    scores = reach_batch(
        tables, jnp.asarray(idx), jnp.asarray(tasks.position, jnp.float32),
        jnp.asarray(tasks.direction, jnp.float32),
        Boxes(lo=jnp.zeros((1, 1, 3)), hi=jnp.zeros((1, 1, 3)), mask=jnp.zeros((1, 1), bool)),
        jax.random.PRNGKey(0), IKConfig(restarts=4), IKParams(),
    )  # fmt: skip
    occ = jnp.zeros((8, 8, 4), bool)
    task6 = jnp.concatenate([jnp.asarray(p), jnp.asarray(n)]).astype(jnp.float32)
    F = np.asarray(scores.score)[:, 0]
    best = designs[int(np.argmax(F))]
    assert F.max() > 5  # the optimum reaches the target
    assert np.sort(F)[-1] - np.sort(F)[-2] > 0.01  # a unique optimum

    config = TrainConfig(
        num_envs=32, num_rounds=20, actions_per_round=100, replay_capacity=30_000,
        learning_starts=10, target_sync_period=20, chunk_size=2000, hidden=64, embed=32,
        updates_per_iteration=4, batch_size=64,
    )  # fmt: skip
    hp = HParams(learning_rate=1e-3, gamma=0.95, eps_decay=1 / 1400, env=EnvParams(p_o=0.0))
    untrained = np.asarray(greedy_design(fns_init(config, env, hp), env.table, task6, occ))
    assert [int(x) for x in untrained if x >= 0] != best  # the untrained policy does not pass
    state, _ = run_training(config, hp, jax.random.PRNGKey(0), env=env, progress=False)
    built = np.asarray(greedy_design(state.params, env.table, task6, occ))
    built = [int(x) for x in built if x >= 0]
    assert built == best, (
        f"greedy {[names[i] for i in built]} != optimum {[names[i] for i in best]}"
    )


@pytest.mark.slow  # two reach programs of the env (~25 s)
def test_batched_reach_equals_vmapped_reach(tiny_library):
    """The env's batched reach test (one solve over K per-lane chains) gives exactly the
    answers of vmapping the one-design reach test, obstacles and per-design keys included."""
    lib = tiny_library
    tables = module_tables(lib)
    cfg = IKConfig(restarts=2, iterations=12)
    rng = np.random.default_rng(0)
    ee = [i for i, m in enumerate(lib.modules) if m.end_effector][0]
    bases = [i for i, m in enumerate(lib.modules) if m.kind == "base"]
    body = [i for i, m in enumerate(lib.modules) if m.kind != "base" and not m.end_effector]
    K, N = 6, 8  # designs of up to 8 modules (the batched solve unrolls N x J joint slots)
    mods = np.full((K, N), -1, np.int32)
    for k in range(K):
        seq = [rng.choice(bases), *rng.choice(body, rng.integers(2, N - 1)), ee]
        mods[k, : len(seq)] = seq
    pos = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], (K, 3))
    d = rng.normal(size=(K, 3))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    for k in range(0, K, 2):  # every other target on its design's tool pose at q = 0
        names = [lib.names[i] for i in mods[k] if i >= 0]
        nq = mujoco.MjModel.from_xml_string(design_mjcf(lib.design(names))).nq
        pos[k], d[k] = mujoco_fk(lib, names, np.zeros(nq))
    pos, d = jnp.asarray(pos, jnp.float32), jnp.asarray(d, jnp.float32)
    occ = jnp.asarray(rng.random((K, 8, 8, 4)) < np.linspace(0, 0.3, K)[:, None, None, None])
    keys = jax.random.split(jax.random.key(3), K)
    prm = EnvParams(eps_p=0.3, eps_n=0.5)  # loose
    one = jax.jit(jax.vmap(make_reach_fn(tables, cfg), in_axes=(0, 0, 0, 0, 0, None)))
    batch = jax.jit(make_reach_batch_fn(tables, cfg))
    a = np.asarray(one(keys, jnp.asarray(mods), pos, d, occ, prm))
    b = np.asarray(batch(keys, jnp.asarray(mods), pos, d, occ, prm))
    np.testing.assert_array_equal(a, b)
    assert a.any() and not a.all()  # both answers occur

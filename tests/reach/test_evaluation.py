"""evaluate(): reached flags, scores, solutions re-checked with MuJoCo C, obstacles, determinism.

All calls but one (the floor test's, without the floor) share one IK configuration (its second
stage runs on the first stage's program) and the lane buckets, so the solver compiles once per
obstacle bucket.
"""

from __future__ import annotations

import dataclasses

import jax
import mujoco
import numpy as np
import pytest

from modarm_jax import evaluate, make_tasks
from modarm_jax.compiler import design_mjcf
from modarm_jax.ik import IKConfig

SLOTS = 8
# stage 2 on stage 1's program; the paper's acceptance: these tests are about the IK on FK targets
CFG = IKConfig(
    restarts=4, stage2_restarts=8, stage2_iterations=96, self_collision=False, torques=False
)

LONG = ["base_pedestal", "shoulder", "bend_90", "elbow", "link_350", "bend_90", "elbow",
        "link_200", "bend_90", "wrist", "gripper"]  # fmt: skip
SHORT = ["base_flange", "shoulder", "link_100", "gripper"]
DEMO = ["base_pedestal", "shoulder", "elbow", "link_500", "elbow", "link_350", "wrist", "elbow",
        "gripper"]  # fmt: skip


def _fk_targets(library, names, n, seed):
    """Reachable targets: tool poses of random in-limit joint angles (MuJoCo C, full MJCF)."""
    d = library.design(names)
    m = mujoco.MjModel.from_xml_string(design_mjcf(d))
    data = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    pos, dirs = [], []
    while len(pos) < n:
        data.qpos[:] = rng.uniform(m.jnt_range[:, 0], m.jnt_range[:, 1])
        mujoco.mj_kinematics(m, data)
        p = data.site_xpos[0].copy()
        if np.all(np.abs(p[:2]) <= 1) and 0 <= p[2] <= 1:
            pos.append(p)
            dirs.append(data.site_xmat[0].reshape(3, 3)[:, 2].copy())
    return np.array(pos), np.array(dirs)


@pytest.fixture(scope="module")
def run(library):
    pos, dirs = _fk_targets(library, LONG, 6, seed=0)
    pos = np.vstack([pos, [[0.9, 0.9, 0.95]]])  # far corner: out of the short arm's reach
    dirs = np.vstack([dirs, [[0, 0, 1]]])
    tasks = make_tasks(pos, dirs)
    ev = evaluate(library, [LONG, SHORT], tasks, key=jax.random.PRNGKey(0), ik_config=CFG,
                  num_slots=SLOTS)  # fmt: skip
    return tasks, ev


def test_long_arm_reaches_fk_targets_and_scores_match_formula(run, library):
    tasks, ev = run
    assert ev.reached.shape == (2, len(tasks))
    assert ev.reached[0, :6].mean() >= 5 / 6
    assert not ev.reached[1, 6]
    for d, names in enumerate([LONG, SHORT]):
        des = library.design(names)
        expected = 10.0 * ev.reached[d] - 0.1 * des.num_joints - 0.1 * des.mass
        np.testing.assert_allclose(ev.score[d], expected)
    ok = (ev.pos_err <= 0.1) & (ev.dir_err <= 0.1) & ev.within_limits & ev.collision_free
    np.testing.assert_array_equal(ev.reached, ok)


def test_reported_solutions_reach_in_mujoco_c(run, library):
    tasks, ev = run
    des = library.design(LONG)
    m = mujoco.MjModel.from_xml_string(design_mjcf(des))
    data = mujoco.MjData(m)
    for t in np.flatnonzero(ev.reached[0]):
        q = ev.joint_solution(0, t)
        assert np.all(q >= m.jnt_range[:, 0] - 1e-6) and np.all(q <= m.jnt_range[:, 1] + 1e-6)
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        err = np.linalg.norm(data.site_xpos[0] - np.asarray(tasks.position[t]))
        assert err <= 0.1 + 1e-4
        n_ee = data.site_xmat[0].reshape(3, 3)[:, 2]
        assert 1 - n_ee @ np.asarray(tasks.direction[t]) <= 0.1 + 1e-4
        assert abs(err - ev.pos_err[0, t]) < 1e-4


def test_obstacles_block_and_targets_inside_obstacles_fail(library):
    pos, dirs = _fk_targets(library, LONG, 2, seed=3)
    # task 0: a cube enclosing the target; task 1: a wall of cubes filling the space around
    # the arm except the base cells (every solution collides).
    wall = [[x, y, z] for x in np.arange(-0.875, 1, 0.25) for y in np.arange(-0.875, 1, 0.25)
            for z in (0.375, 0.625, 0.875)]  # fmt: skip
    tasks = make_tasks(pos, dirs, obstacles=[[pos[0]], wall], check_space=True)
    ev = evaluate(library, [LONG, SHORT], tasks, key=jax.random.PRNGKey(0), ik_config=CFG,
                  num_slots=SLOTS)  # fmt: skip
    assert not ev.reached.any()
    assert not ev.collision_free[0, 1]
    free = make_tasks(pos, dirs)
    ev2 = evaluate(library, [LONG, SHORT], free, key=jax.random.PRNGKey(0), ik_config=CFG,
                   num_slots=SLOTS)  # fmt: skip
    assert ev2.reached[0].any()


def test_same_key_same_result(run, library):
    tasks, ev = run
    ev2 = evaluate(library, [LONG, SHORT], tasks, key=jax.random.PRNGKey(0), ik_config=CFG,
                   num_slots=SLOTS)  # fmt: skip
    np.testing.assert_array_equal(ev.q, ev2.q)
    np.testing.assert_array_equal(ev.reached, ev2.reached)


def test_floor_counts_as_an_obstacle(library):
    """A target on the floor is reached with the tool pointing down, but not pointing up (the
    gripper would have to sit below the floor): without the floor the same pose is reached."""
    tasks = make_tasks([[0.35, 0.1, 0.02], [0.35, 0.1, 0.02]], [[0, 0, -1], [0, 0, 1]])
    ev = evaluate(library, [DEMO, SHORT], tasks, key=jax.random.PRNGKey(0), ik_config=CFG,
                  num_slots=SLOTS)  # fmt: skip
    assert ev.reached[0, 0]
    assert not ev.reached[0, 1]
    up = make_tasks([[0.35, 0.1, 0.02]], [[0, 0, 1]])
    no_floor = dataclasses.replace(CFG, floor=False)
    ev = evaluate(library, [DEMO], up, key=jax.random.PRNGKey(0), ik_config=no_floor,
                  num_slots=SLOTS)  # fmt: skip
    assert ev.reached[0, 0]


def test_chain_cache_is_per_module_object(library):
    """The final check's chain cache answers only for the same module objects: a library
    loaded again (same names, new objects) gets its own, equal, chain."""
    from modarm_jax.library import load_library
    from modarm_jax.reach import cached_chain

    a = cached_chain(library.design(SHORT), SLOTS)
    assert cached_chain(library.design(SHORT), SLOTS) is a
    again = load_library(library.path)
    b = cached_chain(again.design(SHORT), SLOTS)
    assert b is not a
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.bad_input
def test_physical_checks_bad_settings_and_a_library_without_efforts(tmp_path):
    """A library whose joints carry no effort says so once (the torque check passes
    everything); a malformed self_margin or constraints value is a ModarmError."""
    import warnings

    from urdfs import tiny_library, write_library

    from modarm_jax import IKParams, ModarmError
    from modarm_jax.library import load_library

    mods = {n: t.replace(' effort="10"', "") for n, t in tiny_library().items()}
    lib = load_library(write_library(tmp_path / "lib", mods))
    tasks = make_tasks([[0.2, 0.0, 0.3]], [[0.0, 0.0, 1.0]])
    names = ["base", "roll", "link_300", "gripper"]
    cfg = IKConfig(restarts=1, stage2_restarts=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ev = evaluate(lib, names, tasks, ik_config=cfg)
        evaluate(lib, names, tasks, ik_config=cfg)
    said = [w for w in caught if "no joint has an effort limit" in str(w.message)]
    assert len(said) == 1 and np.all(ev.torque_ratio == 0)
    for margin in (-0.01, float("nan"), True):
        with pytest.raises(ModarmError, match="self_margin"):
            evaluate(lib, names, tasks, ik_config=cfg, ik_params=IKParams(self_margin=margin))
    with pytest.raises(ModarmError, match="constraints: expected one of"):
        evaluate(lib, names, tasks, ik_config=cfg, constraints="strict")

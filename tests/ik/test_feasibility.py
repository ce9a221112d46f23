"""The physical checks against MuJoCo C on the exported MJCF: static joint torques equal
qfrc_bias at zero velocity (plus the payload through the tool Jacobian), on the template chain
and on the device-assembled one; every MuJoCo self-contact between checked pairs is found.
And the checks inside solve: a solution that self-collides or overloads a joint is not
reported reached, and the paper's acceptance ignores both."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from modarm_jax.compiler import compile_chain
from modarm_jax.compiler.mjcf import design_mjcf
from modarm_jax.design_search.space import random_design
from modarm_jax.ik import (
    GRAVITY,
    IKConfig,
    as_f32_chain,
    lanes_holding_torques,
    lanes_self_free,
    pack_chain,
    solve,
    with_constraints,
)
from modarm_jax.kinematics import (
    assemble_chain,
    compact_chain,
    design_indices,
    module_tables,
    trim_spheres,
)

DEMO = ["base_pedestal", "shoulder", "elbow", "link_500", "elbow", "link_350", "wrist", "elbow",
        "gripper"]  # fmt: skip
DESIGN6 = ["base_pedestal", "shoulder", "elbow", "link_350", "elbow", "link_200", "wrist",
           "elbow", "wrist", "gripper"]  # fmt: skip
SLOTS = 8

_torques = jax.jit(lambda c, q, pay: lanes_holding_torques(c, pack_chain(c), q, pay))
_self_free = jax.jit(lambda c, q: lanes_self_free(c, pack_chain(c), q, 0.0))


def _torque_ratio(chain, q):
    """[C, B]: the largest |static torque| / effort over the joints, without a payload."""
    effort = np.asarray(chain.effort)[:, None, None]
    return (np.abs(np.asarray(_torques(chain, q, 0.0))) / effort).max(0)


def _model(design, filter_parent=True):
    m = mujoco.MjModel.from_xml_string(design_mjcf(design))
    if not filter_parent:  # link bodies one joint apart are checked too
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_FILTERPARENT
    return m, mujoco.MjData(m)


def _tool_targets(design, q):
    """The tool site's positions and z-axes [B, 3] (float32) of the exported MJCF at q [1, B, S]."""
    m, data = _model(design)
    tool = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool")
    pos, dirs = [], []
    for b in range(q.shape[1]):
        data.qpos[:] = q[0, b, : design.num_joints]
        mujoco.mj_forward(m, data)
        pos.append(data.site_xpos[tool].copy())
        dirs.append(data.site_xmat[tool].reshape(3, 3)[:, 2].copy())
    return np.asarray(pos, np.float32), np.asarray(dirs, np.float32)


def _random_q(chain, n, rng):
    lo, hi = np.asarray(chain.lower), np.asarray(chain.upper)
    q = np.zeros((1, n, SLOTS))
    k = int(chain.num_joints)
    q[0, :, :k] = rng.uniform(lo[:k], hi[:k], (n, k))
    return q


def test_holding_torques_match_mujoco_qfrc_bias(library):
    """At random joint values: the template chain's static torques equal MuJoCo's qfrc_bias
    (zero velocity) to 1e-6 of the largest torque; with a payload, qfrc_bias + J_tool^T m g;
    the device-assembled chain gives the same torques."""
    d = library.design(DEMO)
    ch = compile_chain(d, SLOTS)
    q = _random_q(ch, 6, np.random.default_rng(0))
    n = d.num_joints
    m, data = _model(d)
    tool = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool")
    tau0 = np.asarray(_torques(ch, jnp.asarray(q, jnp.float32), 0.0))[:, 0]  # [S, B]
    tau1 = np.asarray(_torques(ch, jnp.asarray(q, jnp.float32), 1.5))[:, 0]
    for b in range(q.shape[1]):
        data.qpos[:] = q[0, b, :n]
        mujoco.mj_forward(m, data)
        want = data.qfrc_bias.copy()
        scale = np.abs(want).max()
        np.testing.assert_allclose(tau0[:n, b], want, atol=1e-6 * scale)
        jac = np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, data, jac, None, tool)
        with_payload = want + jac.T @ np.array([0.0, 0.0, 1.5 * GRAVITY])
        np.testing.assert_allclose(tau1[:n, b], with_payload, atol=1e-6 * scale)
    assert np.all(np.abs(tau0[n:]) < 1e-9)  # empty slots (MuJoCo's 1e-9 kg bound mass)
    tables = module_tables(library)
    dev = compact_chain(assemble_chain(tables, jnp.asarray(design_indices(library, DEMO))), SLOTS)
    tau_dev = np.asarray(_torques(dev, jnp.asarray(q, jnp.float32), 1.5))[:, 0]
    np.testing.assert_allclose(tau_dev, tau1, atol=1e-5 * np.abs(tau1).max())


def _checked_contacts(m, data, gmod, gframe) -> set:
    """MuJoCo's penetrating contacts between geoms the self-collision rule checks (modules two
    or more apart, different frames)."""
    out = set()
    for c in data.contact[: data.ncon]:
        a, b = c.geom1, c.geom2
        if c.dist < 0 and abs(gmod[a] - gmod[b]) >= 2 and gframe[a] != gframe[b]:
            out.add((min(a, b), max(a, b)))
    return out


def _geom_module_and_frame(m):
    """Each geom's module (its name mII_...) and joint frame (its frameKK ancestor; 0: world)."""

    def frame(b):
        while b:
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)
            if name.startswith("frame"):
                return int(name[5:])
            b = m.body_parentid[b]
        return 0

    gmod = [int(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)[1:3]) for g in range(m.ngeom)]
    return np.array(gmod), np.array([frame(m.geom_bodyid[g]) for g in range(m.ngeom)])


@pytest.mark.parametrize("seed", [0, 1])
def test_self_collision_finds_every_mujoco_self_contact(library, seed):
    """Random designs of the bundled library at random in-limit joint values: every pose where
    MuJoCo C finds two checked geoms penetrating (pairs already touching at q = 0 excepted, as
    the rule skips them) is flagged; false alarms (flagged, no such contact) stay below half
    of the contact-free poses (the sphere covers are up to 25% wider than the geoms)."""
    rng = np.random.default_rng(seed)
    contacts = missed = alarms = poses = 0
    for _ in range(4):
        d = library.design(random_design(rng, library, 12))
        if d.num_joints == 0 or d.num_joints > SLOTS:
            continue
        ch = as_f32_chain(trim_spheres([compile_chain(d, SLOTS)])[0])
        q = _random_q(ch, 48, rng)
        flagged = ~np.asarray(_self_free(ch, jnp.asarray(q, jnp.float32)))[0]
        m, data = _model(d, filter_parent=False)
        gmod, gframe = _geom_module_and_frame(m)
        mujoco.mj_forward(m, data)
        at_zero = _checked_contacts(m, data, gmod, gframe)
        for b in range(q.shape[1]):
            data.qpos[:] = q[0, b, : d.num_joints]
            mujoco.mj_forward(m, data)
            hit = bool(_checked_contacts(m, data, gmod, gframe) - at_zero)
            poses += 1
            contacts += hit
            missed += hit and not flagged[b]
            alarms += flagged[b] and not hit
    assert poses and contacts, "no self-contact in the sample: the test checks nothing"
    assert missed == 0
    assert alarms < 0.5 * (poses - contacts)


def test_solve_rejects_self_collision_and_overloaded_joints(library):
    """The demo design's solutions on FK targets: under the physical checks no reported
    solution self-collides or exceeds an effort; the paper's acceptance reaches at least as
    many, and some of those it reaches fail a physical check."""
    d = library.design(DEMO)
    ch = as_f32_chain(trim_spheres([compile_chain(d, SLOTS)])[0])
    q = _random_q(ch, 64, np.random.default_rng(2))
    pos, dirs = _tool_targets(d, q)
    cfg = IKConfig(restarts=4, floor=False)
    phys = solve(ch, pos, dirs, jax.random.key(0), None, cfg)
    paper = solve(ch, pos, dirs, jax.random.key(0), None, with_constraints(cfg, "paper"))
    reached = np.asarray(phys.reached)
    assert np.all(np.asarray(phys.self_collision_free)[reached])
    assert np.all(np.asarray(phys.torque_ratio)[reached] <= 1.0)
    assert np.asarray(paper.reached).sum() >= reached.sum() > 0
    again = solve(ch, pos, dirs, jax.random.key(0), None, cfg)
    infeasible = ~np.asarray(again.self_collision_free) | (np.asarray(again.torque_ratio) > 1)
    assert infeasible.any()  # the FK poses include self-colliding or overloaded ones


def _where_case(library, per_lane: bool, seed: int, monkeypatch):
    """A `_where` check's inputs: a shared chain or one chain per lane (three designs in turn),
    random joint values q [2, 96, S], lanes needed [2, 96] (40%), and the rng; with tiles of 16
    lanes, so that either kind of chain takes several loop steps."""
    from helpers import designs_with_joints

    from modarm_jax.ik import feasibility
    from modarm_jax.kinematics import stack_chains

    rng = np.random.default_rng(seed)
    designs = designs_with_joints(library, DEMO, 3, seed=seed, max_joints=SLOTS)
    chains = trim_spheres([compile_chain(d, SLOTS) for d in designs])
    B = 96
    ch = as_f32_chain(stack_chains([chains[b % 3] for b in range(B)]) if per_lane else chains[0])
    k = np.asarray(ch.num_joints)[None, :, None] if per_lane else int(ch.num_joints)
    q = jnp.asarray(rng.uniform(-np.pi, np.pi, (2, B, SLOTS)) * (np.arange(SLOTS) < k), jnp.float32)
    need = rng.random((2, B)) < 0.4
    monkeypatch.setattr(feasibility, "_NEED_TILE", 16)
    monkeypatch.setattr(feasibility, "_LANE_TILE", 16)
    return ch, q, need, rng


@pytest.mark.parametrize("per_lane", [False, True])
def test_self_check_of_the_needed_lanes_only_equals_the_full_check_there(
    library, per_lane, monkeypatch
):
    """lanes_self_free_where (the scorer's and the env's check: only the lanes that could be
    reached) flags what lanes_self_free flags on the needed lanes, over several loop steps, and
    passes the others; a shared chain and one chain per lane (three designs in turn)."""
    from modarm_jax.ik import lanes_self_free_where

    ch, q, need, rng = _where_case(library, per_lane, 5, monkeypatch)
    B = q.shape[1]
    full = np.asarray(_self_free(ch, q))
    where = jax.jit(lambda c, q, n: lanes_self_free_where(c, pack_chain(c), q, n, 0.0))
    got = np.asarray(where(ch, q, jnp.asarray(need)))
    np.testing.assert_array_equal(got, np.where(need, full, True))
    assert (~full[need]).any() and full[need].any()  # both outcomes among the needed lanes
    none = np.asarray(where(ch, q, jnp.zeros((2, B), bool)))
    assert none.all()


@pytest.mark.parametrize("per_lane", [False, True])
def test_feasible_where_equals_the_full_checks_on_the_needed_lanes(library, per_lane, monkeypatch):
    """lanes_feasible_where (the solver's in-loop checks: frames, torques, pairs and floor of
    the needed lanes only) equals lanes_self_free, lanes_floor_free and lanes_torque_ratio on
    the needed lanes, over several loop steps, with a payload per target; (True, True, 0)
    elsewhere."""
    from modarm_jax.ik import lanes_feasible_where, lanes_floor_free, lanes_torque_ratio

    ch, q, need, rng = _where_case(library, per_lane, 6, monkeypatch)
    pay = jnp.asarray(rng.uniform(0.0, 2.0, q.shape[1]), jnp.float32)
    need = jnp.asarray(need)
    ratio = np.asarray(
        jax.jit(lambda c, q, p: lanes_torque_ratio(c, pack_chain(c), q, p))(ch, q, pay)
    )
    free = np.asarray(_self_free(ch, q))
    ground = np.asarray(jax.jit(lambda c, q: lanes_floor_free(c, pack_chain(c), q))(ch, q))
    where = jax.jit(
        lambda c, q, n, p: lanes_feasible_where(c, pack_chain(c), q, n, p, 0.0, floor=True)
    )
    got_free, got_ground, got_ratio = (np.asarray(x) for x in where(ch, q, need, pay))
    need = np.asarray(need)
    np.testing.assert_array_equal(got_free, np.where(need, free, True))
    np.testing.assert_array_equal(got_ground, np.where(need, ground, True))
    assert not ground[need].all()  # lanes below the floor among the needed ones
    np.testing.assert_allclose(got_ratio, np.where(need, ratio, 0.0), rtol=1e-6)
    ok = free & (ratio <= 1.0)
    assert (~ok[need]).any() and ok[need].any()  # both outcomes among the needed lanes


def test_physical_reseeds_restart_infeasible_solutions_and_leave_the_paper_path(library):
    """One start, no second stage, on targets of poses that pass the physical checks: the
    mid-solve physical re-seeds reach more of them than none, every reported solution passes
    the full checks, and under the paper's acceptance the program is the one without them."""
    d = library.design(DESIGN6)
    ch = as_f32_chain(trim_spheres([compile_chain(d, SLOTS)])[0])
    q = _random_q(ch, 1024, np.random.default_rng(3))
    q = q[:, np.asarray(_self_free(ch, q))[0] & (_torque_ratio(ch, q)[0] <= 1.0)]
    pos, dirs = _tool_targets(d, q)
    key = jax.random.key(1)
    res = {}
    for n in (0, 3):
        cfg = IKConfig(floor=False, stage2_restarts=0, physical_reseeds=n)
        res[n] = solve(ch, pos, dirs, key, None, cfg)
    reached = np.asarray(res[3].reached)
    assert reached.sum() > np.asarray(res[0].reached).sum()
    q3 = np.asarray(res[3].q)[None]
    assert np.all(np.asarray(_self_free(ch, q3))[0][reached])
    assert np.all(_torque_ratio(ch, q3)[0][reached] <= 1.0)
    # settled starts (ik.driver.SETTLE) and starts reported as they were when they passed a
    # re-seed round come with their own q: the errors and the checks are its errors and checks
    np.testing.assert_array_equal(np.asarray(_self_free(ch, q3))[0], res[3].self_collision_free)
    np.testing.assert_allclose(_torque_ratio(ch, q3)[0], res[3].torque_ratio, rtol=1e-5)
    at_pos, at_dir = _tool_targets(d, q3)
    np.testing.assert_allclose(np.linalg.norm(at_pos - pos, axis=-1), res[3].pos_err, atol=2e-5)
    np.testing.assert_allclose(1.0 - np.sum(at_dir * dirs, -1), res[3].dir_err, atol=2e-5)

    def paper_jaxpr(n):
        cfg = with_constraints(IKConfig(physical_reseeds=n), "paper")
        return str(jax.make_jaxpr(lambda p, t: solve(ch, p, t, key, None, cfg))(pos, dirs))

    assert paper_jaxpr(3) == paper_jaxpr(0)
    # with the floor, the in-loop checks flag the lanes below it: with targets of random poses
    # whose tool is low added, the reported flags are those of the reported q, both occur, and
    # a reached lane is above the floor
    from modarm_jax.ik import lanes_floor_free

    q_any = _random_q(ch, 512, np.random.default_rng(4))
    low_pos, low_dirs = _tool_targets(d, q_any)
    low = low_pos[:, 2] < 0.35
    pos2, dirs2 = np.concatenate([pos, low_pos[low]]), np.concatenate([dirs, low_dirs[low]])
    cfg = IKConfig(stage2_restarts=0, physical_reseeds=3)
    floor = solve(ch, pos2, dirs2, key, None, cfg)
    qf = jnp.asarray(floor.q)[None]
    above = np.asarray(jax.jit(lambda q: lanes_floor_free(ch, pack_chain(ch), q))(qf))[0]
    np.testing.assert_array_equal(np.asarray(floor.collision_free), above)
    assert above.any() and not above.all()
    assert np.all(above[np.asarray(floor.reached)])

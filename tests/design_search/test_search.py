"""Design search on the tiny test library (156 designs of up to 5 modules) and two tasks taken
from the forward kinematics of a known design: exhaustive = brute-force optimum, GA and the
Q-guided beam search find it, results are exact in MuJoCo C, exports, CLI, errors, determinism.

Every search shares one scorer shape (64 designs x 2 tasks, 1 box) and one final-check shape, so
the device IK compiles twice for the whole file.
"""

from __future__ import annotations

import json

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import yourdfpy
from helpers import BATCH, KNOWN, MAXM, mujoco_fk

from modarm_jax.compiler import write_mjcf, write_urdf
from modarm_jax.design_search import (
    FINAL_IK,
    GAConfig,
    beam_search,
    count_designs,
    enumerate_designs,
    search,
    task_features,
)
from modarm_jax.errors import ModarmError, TaskError
from modarm_jax.library import load_design
from modarm_jax.reach import evaluate
from modarm_jax.tasks import make_tasks, tasks_to_json

EPS_P, EPS_N = 0.05, 0.1


@pytest.fixture(scope="module")
def tasks(tiny_library):
    poses = [mujoco_fk(tiny_library, KNOWN, q) for q in ([0.5, 0.8], [-1.0, -0.6])]
    return make_tasks([p for p, _ in poses], [n for _, n in poses], eps_p=EPS_P, eps_n=EPS_N)


@pytest.fixture(scope="module")
def exhaustive(tiny_library, tasks):
    return search(tasks, tiny_library, "exhaustive", max_modules=MAXM, budget=200,
                  batch_sizes=BATCH, key=0)  # fmt: skip


@pytest.fixture(scope="module")
def ga(tiny_library, tasks):
    return search(tasks, tiny_library, "ga", max_modules=MAXM, budget=120, batch_sizes=BATCH,
                  key=3, ga=GAConfig(population=24))  # fmt: skip


def test_exhaustive_is_the_brute_force_optimum(tiny_library, tasks, exhaustive):
    designs = list(enumerate_designs(tiny_library, MAXM))
    assert len(designs) == count_designs(tiny_library, MAXM) == 156 == exhaustive.num_evaluated
    assert len(set(designs)) == len(designs)
    ev = evaluate(tiny_library, designs, tasks, ik_config=FINAL_IK, chunk=64)
    best = float(ev.total_score.max())
    assert exhaustive.feasible and exhaustive.failures == ()
    assert exhaustive.score == pytest.approx(best, abs=1e-6)
    # hand reasoning: the 2-joint arm the targets were made with is the cheapest that reaches
    assert exhaustive.design == KNOWN
    d = tiny_library.design(KNOWN)
    assert exhaustive.score == pytest.approx(2 * 10 - 2 * (0.1 * d.num_joints + 0.1 * d.mass))
    assert exhaustive.mass == pytest.approx(d.mass) and exhaustive.num_joints == 2
    assert len(exhaustive.runners_up) == 5
    assert all(c.score <= exhaustive.score for c in exhaustive.runners_up)
    text = str(exhaustive)
    assert "base -> roll -> pitch -> link_300 -> gripper" in text and "feasible: yes" in text
    js = json.loads(json.dumps(exhaustive.to_json()))
    assert js["feasible"] and js["design"] == list(KNOWN) and len(js["tasks"]) == 2


def test_exhaustive_refuses_a_space_larger_than_the_budget(tiny_library, tasks):
    n = count_designs(tiny_library, 8)
    with pytest.raises(ModarmError, match=f"{n} designs of up to 8 modules exceed the budget 100"):
        search(tasks, tiny_library, "exhaustive", max_modules=8, budget=100)


def test_ga_finds_the_exhaustive_optimum(ga, exhaustive, tiny_library):
    assert ga.method == "ga" and ga.num_evaluated <= 120
    assert ga.feasible
    assert ga.score == pytest.approx(exhaustive.score, abs=1e-6)
    tiny_library.design(ga.design)


def test_same_seed_same_result(ga, tiny_library, tasks):
    again = search(tasks, tiny_library, "ga", max_modules=MAXM, budget=120, batch_sizes=BATCH,
                   key=3, ga=GAConfig(population=24))  # fmt: skip
    assert again.design == ga.design and again.score == ga.score
    assert again.num_evaluated == ga.num_evaluated
    assert [c.names for c in again.runners_up] == [c.names for c in ga.runners_up]
    np.testing.assert_array_equal(again.q, ga.q)


def test_no_design_is_scored_twice(tiny_library, tasks, monkeypatch):
    import modarm_jax.design_search.core as s

    real, seen = s._score_batch, []

    def record(sc, names):
        seen.extend(names)
        real(sc, names)

    monkeypatch.setattr(s, "_score_batch", record)
    r = search(tasks, tiny_library, "ga", max_modules=MAXM, budget=100, batch_sizes=BATCH, key=5,
               ga=GAConfig(population=16))  # fmt: skip
    assert len(seen) == len(set(seen)) == r.num_evaluated <= 100


def test_random_returns_a_valid_design(tiny_library, tasks):
    r = search(tasks, tiny_library, "random", max_modules=MAXM, budget=64, batch_sizes=BATCH, key=1)
    d = tiny_library.design(r.design)
    assert len(d) <= MAXM and r.num_evaluated == 64 and r.method == "random"
    assert r.q.shape == (2, d.num_joints)


def test_solution_reaches_every_target_in_mujoco_c(exhaustive, tiny_library, tasks, tmp_path):
    path = write_mjcf(tiny_library.design(exhaustive.design), tmp_path / "arm.xml")
    m = mujoco.MjModel.from_xml_path(str(path))
    d = mujoco.MjData(m)
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tool")
    for t in range(len(tasks)):
        q = exhaustive.q[t]
        assert np.all(q >= m.jnt_range[:, 0] - 1e-9) and np.all(q <= m.jnt_range[:, 1] + 1e-9)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        err = np.linalg.norm(d.site_xpos[site] - np.asarray(tasks.position[t]))
        n = d.site_xmat[site].reshape(3, 3)[:, 2]
        assert err <= EPS_P and 1 - n @ np.asarray(tasks.direction[t]) <= EPS_N
        assert err == pytest.approx(exhaustive.pos_err[t], abs=1e-4)


def test_exported_urdf_and_mjcf_agree_on_the_tool_pose(exhaustive, tiny_library, tmp_path):
    design = tiny_library.design(exhaustive.design)
    m = mujoco.MjModel.from_xml_path(str(write_mjcf(design, tmp_path / "arm.xml")))
    u = yourdfpy.URDF.load(str(write_urdf(design, tmp_path / "arm.urdf")), load_meshes=False,
                           build_collision_scene_graph=False)  # fmt: skip
    d = mujoco.MjData(m)
    for q in exhaustive.q:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        u.update_cfg(q)
        T = u.get_transform(frame_to="tool", frame_from="world")
        np.testing.assert_allclose(T[:3, 3], d.site_xpos[0], atol=1e-6)
        np.testing.assert_allclose(T[:3, :3], d.site_xmat[0].reshape(3, 3), atol=1e-6)


def test_infeasible_corner_target_is_out_of_reach(tiny_library, tasks):
    pos = [np.asarray(tasks.position[0]), [0.55, 0.55, 0.55]]  # corner, 0.95 m from the base
    far = make_tasks(pos, [np.asarray(tasks.direction[0]), [0, 0, 1]], eps_p=EPS_P, eps_n=EPS_N)
    r = search(far, tiny_library, "random", max_modules=MAXM, budget=64, batch_sizes=BATCH, key=0)
    assert not r.feasible and not r.reached[1]
    (f,) = [f for f in r.failures if f.task == 1]
    assert f.reason == "out of reach" and "closest approach" in f.detail
    assert "out of reach" in str(r)
    assert r.to_json()["tasks"][1]["failure"]["reason"] == "out of reach"


def test_beam_search_follows_the_q_function(tiny_library, tasks, exhaustive):
    from modarm_jax.kinematics import module_tables

    tables = module_tables(tiny_library)
    want = jnp.asarray([tiny_library.index(n) for n in KNOWN] + [-1] * 10, jnp.int32)
    M = len(tiny_library.modules)

    def q_fn(partial, feats):  # hand-made: Q = 1 on the way to KNOWN, 0.5 elsewhere
        assert feats.task.shape == (2, 6) and feats.occupancy.shape == (2, 8, 8, 4)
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


def test_ctrl_c_returns_the_best_so_far(tiny_library, tasks, monkeypatch):
    import modarm_jax.design_search.core as s

    real, calls = s._score_batch, []

    def flaky(sc, names):
        calls.append(len(names))
        if len(calls) > 1:
            raise KeyboardInterrupt
        real(sc, names)

    monkeypatch.setattr(s, "_score_batch", flaky)
    r = search(tasks, tiny_library, "ga", max_modules=MAXM, budget=120, batch_sizes=BATCH, key=0)
    assert r.interrupted and r.num_evaluated == calls[0] and "INTERRUPTED" in str(r)
    tiny_library.design(r.design)


def test_task_features_occupancy():
    t = make_tasks([[0.3, 0.3, 0.5]], [[0, 0, 1]], obstacles=[[0.625, 0.625, 0.375]])
    f = task_features(t)
    assert f.task.shape == (1, 6) and int(f.occupancy.sum()) == 1
    assert bool(f.occupancy[0, 6, 6, 1])


def test_cli_search_writes_all_files(tiny_library, tasks, tmp_path, capsys):
    from modarm_jax.cli import main

    tf = tmp_path / "tasks.json"
    tf.write_text(json.dumps(tasks_to_json(tasks)))
    out = tmp_path / "out"
    rc = main(["--library", str(tiny_library.path), "search", str(tf), "--method", "ga", "--budget",
               "64", "--max-modules", str(MAXM), "--seed", "0", "--out", str(out)])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "best design:" in text and "wrote" in text
    for name in ("design.json", "arm.urdf", "arm.xml", "report.md", "result.json",
                 "target_0.png", "target_1.png"):  # fmt: skip
        assert (out / name).is_file(), name
    design = load_design(out / "design.json", tiny_library)
    res = json.loads((out / "result.json").read_text())
    assert list(design.names) == res["design"] and res["method"] == "ga"
    m = mujoco.MjModel.from_xml_path(str(out / "arm.xml"))
    assert m.njnt == design.num_joints
    assert (out / "target_0.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "## Tasks" in (out / "report.md").read_text()


def test_bad_task_file_names_the_field(tiny_library, tmp_path, capsys):
    from modarm_jax.cli import main

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"tasks": [{"position": [0.1, 0.2], "direction": [0, 0, 1]}]}))
    with pytest.raises(TaskError, match=r"tasks\[0\]\.position"):
        search(bad, tiny_library)
    assert main(["--library", str(tiny_library.path), "search", str(bad), "--out",
                 str(tmp_path / "o")]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "tasks[0].position" in err and "Traceback" not in err


def test_network_q_fn_drives_the_beam_search(tiny_library, tasks):
    import jax

    from modarm_jax.design_search import network_q_fn
    from modarm_jax.kinematics import module_tables
    from modarm_jax.rl import QNetwork

    M = len(tiny_library.modules)
    net = QNetwork(num_modules=M, hidden=16, embed=8)
    params = net.init(jax.random.PRNGKey(0), jnp.full((15,), -1, jnp.int32), jnp.zeros(6),
                      jnp.zeros((8, 8, 4), bool))  # fmt: skip
    res = beam_search(network_q_fn(params), module_tables(tiny_library), tasks, beam_width=4,
                      max_modules=MAXM)  # fmt: skip
    assert len(res.modules) > 0 and np.all(np.diff(res.value) <= 0)
    for row in res.modules:
        d = tiny_library.design([tiny_library.names[i] for i in row if i >= 0])
        assert len(d) <= MAXM


def test_render_falls_back_to_matplotlib_without_gl(exhaustive, tiny_library, tasks, tmp_path,
                                                    monkeypatch):  # fmt: skip
    from modarm_jax.compiler import render_targets

    monkeypatch.setenv("MUJOCO_GL", "disable")
    info = render_targets(tiny_library.design(exhaustive.design), tasks, exhaustive.q, tmp_path)
    assert info.backend == "matplotlib" and "disabled" in info.note
    assert [p.name for p in info.paths] == ["target_0.png", "target_1.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in info.paths)


def test_lighter_neighbours_are_lighter_fitting_one_step_changes(tiny_library):
    from modarm_jax.design_search import lighter_neighbours, module_sets

    s = module_sets(tiny_library)
    mass = {m.name: m.mass for m in tiny_library.modules}
    d = KNOWN
    nb = lighter_neighbours(d, s, mass)
    total = sum(mass[x] for x in d)
    assert nb and len(set(nb)) == len(nb)
    for c in nb:
        assert sum(mass[x] for x in c) < total
        tiny_library.design(c)  # valid: base first, end-effector last
        assert len(c) == len(d) - 1 or sum(a != b for a, b in zip(c, d, strict=True)) == 1
    for p in range(1, len(d) - 1):  # every single deletion of a middle module is offered
        assert (*d[:p], *d[p + 1 :]) in nb


def test_scorer_keys_equal_eager_fold_in():
    """The scorer derives its per-call keys 64 at a time; they are fold_in(key, call)."""
    import jax

    from modarm_jax.design_search import core as ds

    for key in (jax.random.PRNGKey(3), jax.random.key(3), jax.random.key(3, impl="rbg")):
        block = np.asarray(ds._fold_in_block(key, 64))
        for i in (0, 5, 63):
            want = jax.random.fold_in(key, 64 + i)
            if jax.dtypes.issubdtype(want.dtype, jax.dtypes.prng_key):
                want = jax.random.key_data(want)
            np.testing.assert_array_equal(block[i], np.asarray(want))
    typed = jax.random.key(3, impl="rbg")  # the scorer hands on a key of the same kind
    sc = ds._Scorer(*([None] * 7), key=typed, w_j=0.0, w_m=0.0, batch_sizes=(1,), budget=1)
    k = sc.next_key()
    assert jax.random.key_impl(k) == jax.random.key_impl(typed)
    np.testing.assert_array_equal(
        jax.random.key_data(k), jax.random.key_data(jax.random.fold_in(typed, 0))
    )

"""search(): argument checks, determinism, Ctrl-C, results exact in MuJoCo C, and the
`modarm search` command on top of it."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from design_search.search_cases import EPS_N, EPS_P
from helpers import BATCH, MAXM

from modarm_jax.compiler import write_mjcf
from modarm_jax.design_search import TOP_K, GAConfig, check_lanes, count_designs, search
from modarm_jax.errors import ModarmError, TaskError
from modarm_jax.library import load_design
from modarm_jax.reach import DEFAULT_CHUNK
from modarm_jax.tasks import task_bucket, tasks_to_json


@pytest.mark.bad_input
def test_exhaustive_refuses_a_space_larger_than_the_budget(tiny_library, tasks):
    n = count_designs(tiny_library, 8)
    with pytest.raises(ModarmError, match=f"{n} designs of up to 8 modules exceed the budget 100"):
        search(tasks, tiny_library, "exhaustive", max_modules=8, budget=100)


def test_check_lanes_hold_the_final_check_in_one_batch_per_task_bucket():
    for designs in (1, 3, TOP_K + 1, 41, 3000):
        for n in range(1, 150):
            lanes, need = check_lanes(n, designs), designs * task_bucket(n)
            assert lanes & (lanes - 1) == 0 and 64 <= lanes <= DEFAULT_CHUNK
            assert lanes >= min(need, DEFAULT_CHUNK)  # the final check: one batch
            assert lanes == 64 or lanes < 2 * need  # no more than twice its lanes
            assert lanes == check_lanes(task_bucket(n), designs)  # one program per task bucket
    assert check_lanes(8) == check_lanes(8, TOP_K + 1)


def test_same_seed_same_result(ga, tiny_library, tasks):
    again = search(tasks, tiny_library, "ga", max_modules=MAXM, budget=120, batch_sizes=BATCH,
                   key=3, ga=GAConfig(population=24))  # fmt: skip
    assert again.design == ga.design and again.score == ga.score
    assert again.num_evaluated == ga.num_evaluated
    assert [c.names for c in again.runners_up] == [c.names for c in ga.runners_up]
    np.testing.assert_array_equal(again.q, ga.q)


def test_ctrl_c_returns_the_best_so_far(tiny_library, tasks, monkeypatch):
    from modarm_jax.design_search import scorer as s

    real, calls = s.score_batch, []

    def flaky(sc, names):
        calls.append(len(names))
        if len(calls) > 1:
            raise KeyboardInterrupt
        real(sc, names)

    monkeypatch.setattr(s, "score_batch", flaky)
    r = search(tasks, tiny_library, "ga", max_modules=MAXM, budget=120, batch_sizes=BATCH, key=0)
    assert r.interrupted and r.num_evaluated == calls[0] and "INTERRUPTED" in str(r)
    tiny_library.design(r.design)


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


def test_cli_search_writes_all_files(tiny_library, tasks, tmp_path, capsys):
    from modarm_jax.cli import main

    tf = tmp_path / "tasks.json"
    tf.write_text(json.dumps(tasks_to_json(tasks)))
    out = tmp_path / "out"
    rc = main(["--library", str(tiny_library.path), "search", str(tf), "--method", "ga", "--budget",
               "64", "--max-modules", str(MAXM), "--seed", "0", "--pictures", "--out", str(out)])  # fmt: skip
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


@pytest.mark.bad_input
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

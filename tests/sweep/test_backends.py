"""The driver and its backends: the dry run prints the plan, the tiny grid's local run writes
its report (point files, results / summary / curves tables, sweep.json, the two plots), a rerun
trains nothing, Ctrl-C keeps the finished blocks and the rerun trains the rest, the Ray backend
equals the local one, and changed held-out tasks are rescored from the saved networks. The tests
of the local run share one run (conftest.local_run), so they stay in this one file."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from modarm_jax.cli import main
from modarm_jax.sweep import backends, load_sweep


def test_dry_run_prints_the_plan_and_trains_nothing(tmp_path, tiny_grid, capsys):
    assert main(["sweep", str(tiny_grid), "--out", str(tmp_path / "o"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "4 points" in out and "2 block(s) of 2" in out
    assert not (tmp_path / "o").exists()


def test_local_run_writes_points_table_and_plots(local_run, records):
    res, _ = local_run
    out = res.out
    assert res.trained == 4 and res.skipped == 0
    recs = records(out)
    assert sorted(recs) == sorted(p.id for p in res.points)
    for r in recs.values():
        assert (out / "points" / f"{r['id']}.msgpack").stat().st_size > 0
        assert len(r["rounds"]["episodes"]) == 2 and len(r["eval"]["success"]) == 4
        assert all(d and d[0].startswith("base") for d in r["eval"]["designs"])
        assert r["timing"]["block_size"] == 2 and r["timing"]["block_points"] == 2
    rows = (out / "results.csv").read_text().splitlines()
    assert rows[0].split(",")[:5] == ["id", "algo", "learning_rate", "w_m", "seed"]
    assert "success" in rows[0] and "mass_kg" in rows[0] and "wall_s" in rows[0]
    assert len(rows) == 5
    md = (out / "results.md").read_text()
    assert "| rank | algo" in md and md.count("| ddqn_per") == 4
    assert len((out / "summary.csv").read_text().splitlines()) == 5
    assert len((out / "curves.csv").read_text().splitlines()) == 1 + 4 * 2
    for f in ("reward_curves.png", "heatmap.png"):
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f
    assert json.loads((out / "sweep.json").read_text())["finished"] == 4


def test_rerun_trains_nothing(local_run, run_tiny, monkeypatch):
    res, cache = local_run
    mtimes = {p: p.stat().st_mtime_ns for p in (res.out / "points").iterdir()}
    calls = []
    monkeypatch.setattr(backends, "run_block", lambda job, **k: calls.append(job) or [])
    again = run_tiny(res.out)
    assert calls == [] and again.trained == 0 and again.skipped == 4
    assert {p: p.stat().st_mtime_ns for p in (res.out / "points").iterdir()} == mtimes


def test_ctrl_c_keeps_finished_blocks_and_the_rerun_trains_the_rest(
    local_run, run_tiny, records, tmp_path, monkeypatch
):
    res, cache = local_run
    real, calls = backends.run_block, []

    def second_block_interrupted(job, **kw):
        calls.append(job.ids)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(job, **kw)

    monkeypatch.setattr(backends, "run_block", second_block_interrupted)
    out = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt):
        run_tiny(out)
    assert sorted(records(out)) == sorted(calls[0])  # the first block's points are kept
    calls.clear()
    monkeypatch.setattr(
        backends, "run_block", lambda job, **kw: calls.append(job.ids) or real(job, **kw)
    )
    again = run_tiny(out)
    assert again.trained == 2 and again.skipped == 2 and len(calls) == 1
    local, resumed = records(res.out), records(out)
    assert sorted(local) == sorted(resumed)
    for k in local:
        assert resumed[k]["rounds"] == local[k]["rounds"] and resumed[k]["eval"] == local[k]["eval"]


@pytest.mark.slow  # Ray start-up and workers: ~40 s; the local backend's plumbing is tested above
@pytest.mark.filterwarnings("ignore:os.fork")  # Ray starts its processes with fork + exec
def test_ray_backend_equals_local(local_run, run_tiny, records, tmp_path):
    pytest.importorskip("ray")
    res, cache = local_run
    ray_res = run_tiny(tmp_path / "ray", backend="ray", num_cpus=2, compile_cache=cache)
    assert ray_res.trained == 4
    local, remote = records(res.out), records(ray_res.out)
    assert sorted(local) == sorted(remote)
    for k, a in local.items():
        b = remote[k]
        assert b["timing"]["backend"] == "ray"
        assert a["eval"] == b["eval"]
        for f in ("episodes", "successes"):
            assert a["rounds"][f] == b["rounds"][f]
        for f in ("return_sum", "max_q"):
            np.testing.assert_allclose(a["rounds"][f], b["rounds"][f], rtol=1e-5)
    assert (ray_res.out / "results.csv").read_text().splitlines()[0] == (
        (res.out / "results.csv").read_text().splitlines()[0]
    )


@pytest.mark.slow
def test_changed_eval_rescores_from_saved_networks(local_run, run_tiny, records, tiny_grid,
                                                   tmp_path):  # fmt: skip
    """Other held-out tasks: the points are rescored from points/*.msgpack, not retrained."""
    import shutil

    res, _ = local_run
    out = tmp_path / "rescore"
    shutil.copytree(res.out, out)
    sw = load_sweep(tiny_grid)
    sw = dataclasses.replace(sw, eval=dataclasses.replace(sw.eval, tasks=3, seed=7))
    again = run_tiny(out, sweep=sw)
    assert again.trained == 0 and again.rescored == 4
    assert all(len(r["eval"]["success"]) == 3 for r in records(out).values())


@pytest.mark.bad_input
def test_a_damaged_network_file_is_trained_again_not_rescored(tmp_path, capsys):
    """A finished point of another evaluation is rescored from its network file; when that
    file is garbage the point is trained again (said on stderr) instead of failing a rescore."""
    from types import SimpleNamespace

    from flax import serialization

    from modarm_jax.sweep import backends

    points = [SimpleNamespace(id="good"), SimpleNamespace(id="bad")]
    for p in points:
        (tmp_path / f"{p.id}.json").write_text(json.dumps({"eval": {"fingerprint": "old"}}))
    (tmp_path / "good.msgpack").write_bytes(serialization.msgpack_serialize({"w": np.ones(2)}))
    (tmp_path / "bad.msgpack").write_bytes(b"\x93garbage\x00\x01")
    done, stale, todo = backends._resume_state(points, tmp_path, "new")
    assert not done and [p.id for p in stale] == ["good"] and [p.id for p in todo] == ["bad"]
    assert "bad.msgpack: unreadable network" in capsys.readouterr().err

"""The report of the tiny grid's local run: point files, results / summary / curves tables,
sweep.json and the two plots."""

from __future__ import annotations

import json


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

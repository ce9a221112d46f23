"""Hyperparameter sweeps: grid files (expansion, ids, compile groups, blocks, errors before any
jit), vmapped points equal the same points trained alone, the tiny grid end to end (table,
plots), resume and Ctrl-C, and the Ray backend equal to the local one.

The end-to-end tests share one local run of experiments/sweeps/tiny.toml (the tiny preset on the
bundled library, 2 blocks of 2 points); its compiled programs go to a persistent compilation
cache that the Ray workers load instead of compiling again.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest
from helpers import ROOT

from modarm_jax.rl import (
    EnvParams,
    HParams,
    TrainConfig,
    make_env,
    make_toy_reach_fn,
    run_training,
    toy_module_table,
)
from modarm_jax.sweep import core as S

TINY = ROOT / "experiments/sweeps/tiny.toml"
PAPER = ROOT / "experiments/sweeps/paper.toml"


def _quiet(_msg: str) -> None:
    pass


def _grid(tmp_path: Path, text: str, name: str = "g.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# ----------------------------------------------------------------------------- grid files


def test_paper_grid_expands_to_two_compile_groups():
    sw = S.load_sweep(PAPER)
    assert (
        sw.name == "paper" and sw.seeds == (0, 1, 2, 3) and sw.heatmap == ("learning_rate", "w_m")
    )
    assert sw.config.replay_capacity >= sw.config.num_iterations * sw.config.num_envs
    points = S.expand(sw)
    assert len(points) == 2 * 3 * 2 * 2 * 2 * 4
    groups = S.compile_groups(points)
    assert sorted(c.algo for c in groups) == ["ddqn_per", "dqn"]
    by_algo = {c.algo: ps for c, ps in groups.items()}
    assert len(by_algo["ddqn_per"]) == 96  # every alpha x beta x lr x w_m x seed
    assert len(by_algo["dqn"]) == 24  # alpha / beta have no effect without PER: trained once
    for c, ps in groups.items():  # one static config per group, hparams vary inside
        assert all(p.config == c for p in ps)
        assert len({(p.hparams.learning_rate, p.hparams.env.w_m) for p in ps}) == 6
    assert len(S.unique_points(points)) == 120


def test_point_ids_are_stable_hashes_of_config_hparams_seed_and_context():
    sw = S.load_sweep(TINY)
    a, b = S.expand(sw), S.expand(sw)
    assert [p.id for p in a] == [p.id for p in b]
    assert len({p.id for p in a}) == 4
    p = a[0]
    assert S.point_id(p.config, p.hparams, p.seed) == p.id
    assert S.point_id(dataclasses.replace(p.config, chunk_size=7), p.hparams, p.seed) == p.id
    assert S.point_id(p.config, p.hparams, p.seed + 1) != p.id
    assert S.point_id(p.config, p.hparams.replace(gamma=0.9), p.seed) != p.id
    assert S.point_id(dataclasses.replace(p.config, hidden=8), p.hparams, p.seed) != p.id
    assert S.point_id(p.config, p.hparams, p.seed, context="other library") != p.id


def test_static_axes_split_compile_groups(tmp_path):
    path = _grid(tmp_path, """
preset = "tiny"
seeds = [3, 5]
[hparams]
gamma = 0.9
[grid]
hidden = [16, 32]
learning_rate = [1e-3, 1e-4, 3e-4]
"env.w_j" = [0.2]
""")  # fmt: skip
    sw = S.load_sweep(path)
    points = S.expand(sw)
    assert len(points) == 2 * 3 * 2
    groups = S.compile_groups(points)
    assert sorted(c.hidden for c in groups) == [16, 32]
    for ps in groups.values():
        assert len(ps) == 6 and {p.seed for p in ps} == {3, 5}
        assert {p.hparams.learning_rate for p in ps} == {1e-3, 1e-4, 3e-4}
        assert all(p.hparams.gamma == 0.9 and p.hparams.env.w_j == 0.2 for p in ps)
    assert sw.heatmap == ("hidden", "learning_rate")  # default: the first two axes


def test_sub_grids_are_united_and_duplicates_trained_once(tmp_path):
    path = _grid(tmp_path, """
preset = "tiny"
[[grid]]
algo = ["dqn"]
alpha = [0.4, 0.6]
[[grid]]
algo = ["ddqn_per", "dqn"]
alpha = [0.4, 0.6]
""")  # fmt: skip
    points = S.expand(S.load_sweep(path))
    assert len(points) == 6
    uniq = S.unique_points(points)
    assert sorted((p.config.algo, p.hparams.alpha) for p in uniq) == [
        ("ddqn_per", 0.4), ("ddqn_per", 0.6), ("dqn", 0.4)  # dqn: the preset's alpha
    ]  # fmt: skip


def test_blocks_pad_the_short_last_block_with_its_last_point():
    points = S.expand(S.load_sweep(PAPER))[:5]
    blocks = S.make_blocks(points, 2)
    assert [n for _, n in blocks] == [2, 2, 1]
    assert all(len(b) == 2 for b, _ in blocks)
    assert blocks[-1][0] == [points[4], points[4]]
    assert [S.block_size(n, 16) for n in (1, 5, 16, 17, 24, 96)] == [1, 5, 16, 9, 12, 16]
    assert S.block_size(4, 3) == 2  # tiny.toml: 2 blocks of 2


def test_paths_are_relative_to_the_grid_file_and_train_tasks_set_the_tolerances(tmp_path):
    from modarm_jax.tasks import load_tasks

    tasks = ROOT / "experiments/tasks/demo_tasks.json"
    (tmp_path / "t.json").write_text(tasks.read_text())
    path = _grid(tmp_path, """
library = "lib"
train_tasks = "t.json"
[grid]
gamma = [0.9]
""")  # fmt: skip
    sw = S.load_sweep(path)
    assert sw.library == tmp_path / "lib" and sw.train_tasks == tmp_path / "t.json"
    t = load_tasks(tasks)
    assert sw.hparams.env.eps_p == pytest.approx(float(np.min(t.eps_p)))
    assert sw.hparams.env.eps_n == pytest.approx(float(np.min(t.eps_n)))


def test_add_parser_wires_the_sweep_command_into_a_cli():
    import argparse

    p = argparse.ArgumentParser()
    p.add_argument("--library")
    S.add_parser(p.add_subparsers(dest="command"))
    args = p.parse_args(["--library", "L", "sweep", "g.toml", "--backend", "ray", "--address",
                         "auto", "--block", "4"])  # fmt: skip
    assert args.func is S.cmd_sweep and args.grid == "g.toml" and args.library == "L"
    assert args.backend == "ray" and args.address == "auto" and args.block == 4


BAD = [
    ('preset = "tiny"\nbogus = 1\n[grid]\ngamma = [0.9]\n', "bogus"),
    ("[grid]\nlearning_rat = [0.1]\n", "learning_rat"),
    ('[grid]\nalgo = ["ddqn", "sarsa"]\n', "sarsa"),
    ("[grid]\nlearning_rate = []\n", "learning_rate = []"),
    ('[grid]\nlearning_rate = [1e-3, "fast"]\n', "'fast'"),
    ("[grid]\nhidden = [16.5]\n", "hidden = 16.5"),
    ("[grid]\nw_m = [true]\n", "w_m = True"),
    ("[grid]\ngamma = 0.9\n", "gamma = 0.9"),
    ("[config]\nbatch_size = 0\n[grid]\ngamma = [0.9]\n", "batch_size = 0"),
    ("[hparams]\nnum_envs = 2\n[grid]\ngamma = [0.9]\n", "num_envs"),
    ("seeds = 0\n[grid]\ngamma = [0.9]\n", "seeds = 0"),
    ('preset = "huge"\n[grid]\ngamma = [0.9]\n', "huge"),
    ("[grid]\nseed = [1, 2]\n", "seeds = ..."),
    ("[eval]\ntask = 3\n[grid]\ngamma = [0.9]\n", "task"),
    ('[eval]\ntasks = "missing.json"\n[grid]\ngamma = [0.9]\n', "missing.json"),
    ('[plot]\nheatmap = ["gamma", "beta"]\n[grid]\ngamma = [0.9]\n', "'beta'"),
    ("[grid]\nnum_envs = [8]\nreplay_capacity = [4]\n", "replay_capacity"),
    ("name = 'x'\n[grid\n", "not valid TOML"),
    ('preset = "tiny"\n', "no [grid]"),
]


@pytest.mark.parametrize("text,needle", BAD)
def test_bad_grid_files_raise_naming_file_field_and_value(tmp_path, monkeypatch, text, needle):
    def no_jit(*a, **k):
        raise AssertionError("jit called before the grid was validated")

    monkeypatch.setattr(jax, "jit", no_jit)
    path = _grid(tmp_path, text, "bad_grid.toml")
    with pytest.raises(S.SweepError) as e:
        S.load_sweep(path)
    msg = str(e.value)
    assert "bad_grid.toml" in msg and needle in msg, msg


def test_cli_bad_grid_exits_2_with_the_message(tmp_path, capsys):
    path = _grid(tmp_path, '[grid]\nalgo = ["sarsa"]\n')
    assert S.main([str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "modarm: error:" in err and "algo = 'sarsa'" in err and "g.toml" in err
    assert not (tmp_path / "out").exists()


def test_dry_run_prints_the_plan_and_trains_nothing(tmp_path, capsys):
    assert S.main([str(TINY), "--out", str(tmp_path / "o"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "4 points" in out and "2 block(s) of 2" in out
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------- vmapped == trained alone

SMALL = TrainConfig(
    num_envs=2, num_rounds=2, actions_per_round=20, replay_capacity=80, batch_size=8,
    learning_starts=6, target_sync_period=8, hidden=16, embed=8, chunk_size=20,
)  # fmt: skip


@pytest.fixture(scope="module")
def toy_env():
    table, lengths = toy_module_table()
    return make_env(table, make_toy_reach_fn(table, lengths), num_slots=6)


def test_vmapped_points_equal_the_same_points_trained_alone(toy_env):
    hps = [
        HParams(learning_rate=1e-3, alpha=0.6, eps_decay=1e-2),
        HParams(learning_rate=3e-4, beta=0.9, eps_decay=2e-2, env=EnvParams(w_m=0.3)),
    ]
    # a padded block: [a, b, b], seeds 0, 1, 1 (the padding repeats the last point)
    params, metrics, _ = S.train_points(toy_env, SMALL, [hps[0], hps[1], hps[1]], [0, 1, 1])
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


# ------------------------------------------------------------------- the tiny grid end to end


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("sweep")
    cache = base / "jax_cache"
    res = S.run_sweep(
        S.load_sweep(TINY), base / "local", compile_cache=cache, progress=False, log=_quiet
    )
    return res, cache


def _records(out: Path) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in (out / "points").glob("*.json")}


def test_local_run_writes_points_table_and_plots(local_run):
    res, _ = local_run
    out = res.out
    assert res.trained == 4 and res.skipped == 0
    recs = _records(out)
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


def test_rerun_trains_nothing(local_run, monkeypatch):
    res, cache = local_run
    mtimes = {p: p.stat().st_mtime_ns for p in (res.out / "points").iterdir()}
    calls = []
    monkeypatch.setattr(S, "run_block", lambda job, **k: calls.append(job) or [])
    again = S.run_sweep(S.load_sweep(TINY), res.out, progress=False, log=_quiet)
    assert calls == [] and again.trained == 0 and again.skipped == 4
    assert {p: p.stat().st_mtime_ns for p in (res.out / "points").iterdir()} == mtimes


def test_ctrl_c_keeps_finished_blocks_and_the_rerun_trains_the_rest(local_run, tmp_path,
                                                                    monkeypatch):  # fmt: skip
    res, cache = local_run
    real, calls = S.run_block, []

    def second_block_interrupted(job, **kw):
        calls.append(job.ids)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(job, **kw)

    monkeypatch.setattr(S, "run_block", second_block_interrupted)
    out = tmp_path / "interrupted"
    with pytest.raises(KeyboardInterrupt):
        S.run_sweep(S.load_sweep(TINY), out, progress=False, log=_quiet)
    assert sorted(_records(out)) == sorted(calls[0])  # the first block's points are kept
    calls.clear()
    monkeypatch.setattr(S, "run_block", lambda job, **kw: calls.append(job.ids) or real(job, **kw))
    again = S.run_sweep(S.load_sweep(TINY), out, progress=False, log=_quiet)
    assert again.trained == 2 and again.skipped == 2 and len(calls) == 1
    local, resumed = _records(res.out), _records(out)
    assert sorted(local) == sorted(resumed)
    for k in local:
        assert resumed[k]["rounds"] == local[k]["rounds"] and resumed[k]["eval"] == local[k]["eval"]


@pytest.mark.filterwarnings("ignore:os.fork")  # Ray starts its processes with fork + exec
def test_ray_backend_equals_local(local_run, tmp_path):
    pytest.importorskip("ray")
    res, cache = local_run
    ray_res = S.run_sweep(
        S.load_sweep(TINY), tmp_path / "ray", backend="ray", num_cpus=2, compile_cache=cache,
        progress=False, log=_quiet,
    )  # fmt: skip
    assert ray_res.trained == 4
    local, remote = _records(res.out), _records(ray_res.out)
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
def test_changed_eval_rescores_from_saved_networks(local_run, tmp_path):
    """Other held-out tasks: the points are rescored from points/*.msgpack, not retrained."""
    import shutil

    res, _ = local_run
    out = tmp_path / "rescore"
    shutil.copytree(res.out, out)
    sw = S.load_sweep(TINY)
    sw = dataclasses.replace(sw, eval=dataclasses.replace(sw.eval, tasks=3, seed=7))
    again = S.run_sweep(sw, out, progress=False, log=_quiet)
    assert again.trained == 0 and again.rescored == 4
    assert all(len(r["eval"]["success"]) == 3 for r in _records(out).values())
